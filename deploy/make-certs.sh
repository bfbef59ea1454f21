#!/bin/sh
# Make a local certificate authority, the router's TLS certificate, one client certificate per
# identity (the certificate's common name is the identity the router's access control matches),
# and one generated password per identity, into DIR (default: deploy/certs, which git ignores).
#
#   deploy/make-certs.sh [DIR]
#
# Files written (nothing here is ever committed):
#   ca.pem ca.key                      the local CA (keep ca.key off the robots)
#   router.pem router.key              server certificate, names: localhost, router, 127.0.0.1, ::1
#   <id>.pem <id>.key                  client certificates for store, learner, recovery, cell
#   <id>.password                      that identity's Zenoh password
#   credentials.txt                    the router's user:password dictionary
# Existing passwords are kept, so re-running renews the certificates without changing credentials.
# Set ROBOCELL_CERT_DAYS to change the validity (default 825 days).
set -eu

DIR=${1:-$(dirname "$0")/certs}
DAYS=${ROBOCELL_CERT_DAYS:-825}
IDENTITIES="store learner recovery cell"

command -v openssl >/dev/null 2>&1 || { echo "make-certs.sh: openssl not found on PATH" >&2; exit 1; }
mkdir -p "$DIR"
chmod 700 "$DIR"
umask 077
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

new_key() {
    # EC P-256 in PKCS#8, which rustls (Zenoh's TLS) reads.
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
}

# Certificate authority.
new_key "$DIR/ca.key"
cat >"$WORK/ca.ext" <<CAEXT
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
CAEXT
openssl req -new -key "$DIR/ca.key" -out "$WORK/ca.csr" -subj "/O=robocell/CN=robocell local CA"
openssl x509 -req -in "$WORK/ca.csr" -signkey "$DIR/ca.key" -out "$DIR/ca.pem" -days "$DAYS" \
    -extfile "$WORK/ca.ext" 2>/dev/null

# sign NAME EXTFILE: a certificate for NAME's key, signed by the CA.
sign() {
    openssl req -new -key "$DIR/$1.key" -out "$WORK/$1.csr" -subj "/O=robocell/CN=$1"
    openssl x509 -req -in "$WORK/$1.csr" -CA "$DIR/ca.pem" -CAkey "$DIR/ca.key" \
        -CAcreateserial -CAserial "$WORK/ca.srl" -out "$DIR/$1.pem" -days "$DAYS" \
        -extfile "$2" 2>/dev/null
}

# Router: a TLS server; the names are the ones clients dial (loopback and the compose service name).
new_key "$DIR/router.key"
cat >"$WORK/router.ext" <<SRVEXT
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = serverAuth, clientAuth
subjectAltName = DNS:localhost, DNS:router, IP:127.0.0.1, IP:::1
SRVEXT
sign router "$WORK/router.ext"

for id in $IDENTITIES; do
    new_key "$DIR/$id.key"
    cat >"$WORK/$id.ext" <<CLIEXT
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = clientAuth
subjectAltName = DNS:$id
CLIEXT
    sign "$id" "$WORK/$id.ext"
    if [ ! -s "$DIR/$id.password" ]; then
        openssl rand -hex 24 >"$DIR/$id.password"
    fi
done

: >"$DIR/credentials.txt"
for id in $IDENTITIES; do
    printf '%s:%s\n' "$id" "$(cat "$DIR/$id.password")" >>"$DIR/credentials.txt"
done

# The directory stays private to its owner (mode 700); the files in it are readable so that the
# containers' unprivileged user can read the single files docker-compose.yml mounts. The CA key is
# never mounted and stays owner-only.
chmod 644 "$DIR"/*.pem "$DIR"/*.key "$DIR"/*.password "$DIR/credentials.txt"
chmod 600 "$DIR/ca.key"
echo "make-certs.sh: wrote CA, router and client certificates ($IDENTITIES) and credentials to $DIR"
