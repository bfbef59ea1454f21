#!/bin/sh
# Make (or extend) a local certificate authority, the router's TLS certificate, and one client
# certificate and generated password per identity, into DIR (default: deploy/certs, which git ignores).
#
#   deploy/make-certs.sh [-c CELL]... [-n HOST_OR_IP]... [DIR]
#
#   -c CELL        make the identities of this cell (repeatable; default cell1)
#   -n HOST_OR_IP  a name or address clients dial the router by, added to the router certificate's
#                  subjectAltName (repeatable; always there: localhost, router, 127.0.0.1, ::1)
#
# Every identity is <cell>.<role> for the roles store learner recovery cell recorder: the
# certificate's common name and the Zenoh username, which the router's access control matches.
# Files written, each directory mode 700 and each file mode 600 (nothing here is ever committed):
#   ca/ca.pem ca/ca.key                          the local CA (keep ca/ off the robots)
#   router/ca.pem router.pem router.key credentials.txt
#                                                the router's certificate and user:password dictionary
#   <cell>/<role>/ca.pem <role>.pem <role>.key <role>.password
#                                                one identity: only the process running it gets this directory
# An existing CA is reused (certificates already handed out stay valid) and existing passwords are
# kept; the router and the named cells' certificates are renewed. credentials.txt lists every
# identity found under DIR, so cells made by earlier runs keep their access.
# Set ROBOCELL_CERT_DAYS to change the validity (default 825 days).
set -eu

CELLS=""
NAMES=""
bad() { echo "make-certs.sh: bad $1 '$2' ($3)" >&2; exit 2; }
while getopts "c:n:" option; do
    case "$option" in
        c) case "$OPTARG" in
               "" | [!A-Za-z0-9]* | *[!A-Za-z0-9._-]* | ca | router)
                   bad "cell id" "$OPTARG" "letters, digits, . _ -, starting with a letter or digit; not ca or router" ;;
           esac
           # An identity's certificate is named <cell>.<role>: X.509 caps a common name at 64 characters.
           [ ${#OPTARG} -le 55 ] || bad "cell id" "$OPTARG" "at most 55 characters"
           CELLS="$CELLS $OPTARG" ;;
        n) case "$OPTARG" in
               "" | -* | *[!A-Za-z0-9.:-]*) bad "host name or address" "$OPTARG" "letters, digits, . : -; not starting with -" ;;
           esac
           NAMES="$NAMES $OPTARG" ;;
        *) echo "usage: make-certs.sh [-c CELL]... [-n HOST_OR_IP]... [DIR]" >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
DIR=${1:-$(dirname "$0")/certs}
DAYS=${ROBOCELL_CERT_DAYS:-825}
CELLS=${CELLS:-cell1}
ROLES="store learner recovery cell recorder"

# The router certificate's names: the ones clients dial.
SAN="DNS:localhost, DNS:router, IP:127.0.0.1, IP:::1"
for name in $NAMES; do
    case "$name" in
        *:* | *[!0-9.]*) case "$name" in *:*) SAN="$SAN, IP:$name" ;; *) SAN="$SAN, DNS:$name" ;; esac ;;
        *) SAN="$SAN, IP:$name" ;;
    esac
done
command -v openssl >/dev/null 2>&1 || { echo "make-certs.sh: openssl not found on PATH" >&2; exit 1; }
umask 077
mkdir -p "$DIR/ca" "$DIR/router"
chmod 700 "$DIR" "$DIR/ca" "$DIR/router"
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

new_key() {
    # EC P-256 in PKCS#8, which rustls (Zenoh's TLS) reads.
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
}

# Certificate authority: made once, then reused.
if [ -s "$DIR/ca/ca.key" ] && [ -s "$DIR/ca/ca.pem" ]; then
    echo "make-certs.sh: reusing the CA in $DIR/ca" >&2
else
    new_key "$DIR/ca/ca.key"
    cat >"$WORK/ca.ext" <<CAEXT
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
CAEXT
    openssl req -new -key "$DIR/ca/ca.key" -out "$WORK/ca.csr" -subj "/O=robocell/CN=robocell local CA"
    openssl x509 -req -in "$WORK/ca.csr" -signkey "$DIR/ca/ca.key" -out "$DIR/ca/ca.pem" -days "$DAYS" \
        -extfile "$WORK/ca.ext" 2>/dev/null
fi

# sign OUTDIR FILE CN EXTFILE: a new key OUTDIR/FILE.key and its certificate OUTDIR/FILE.pem for CN,
# signed by the CA, with the CA certificate next to them.
sign() {
    new_key "$1/$2.key"
    openssl req -new -key "$1/$2.key" -out "$WORK/$2.csr" -subj "/O=robocell/CN=$3"
    openssl x509 -req -in "$WORK/$2.csr" -CA "$DIR/ca/ca.pem" -CAkey "$DIR/ca/ca.key" \
        -CAcreateserial -CAserial "$WORK/ca.srl" -out "$1/$2.pem" -days "$DAYS" -extfile "$4" 2>/dev/null
    cp "$DIR/ca/ca.pem" "$1/ca.pem"
}

# Router: a TLS server.
cat >"$WORK/router.ext" <<SRVEXT
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = serverAuth, clientAuth
subjectAltName = $SAN
SRVEXT
sign "$DIR/router" router router "$WORK/router.ext"

for cell in $CELLS; do
    for role in $ROLES; do
        out="$DIR/$cell/$role"
        mkdir -p "$out"
        chmod 700 "$DIR/$cell" "$out"
        cat >"$WORK/client.ext" <<CLIEXT
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = clientAuth
subjectAltName = DNS:$cell.$role
CLIEXT
        sign "$out" "$role" "$cell.$role" "$WORK/client.ext"
        if [ ! -s "$out/$role.password" ]; then
            openssl rand -hex 24 >"$out/$role.password"
        fi
    done
done

# The dictionary: every identity under DIR, made by this run or an earlier one.
: >"$WORK/credentials.txt"
for password in "$DIR"/*/*/*.password; do
    [ -f "$password" ] || continue
    role=$(basename "$password" .password)
    cell=$(basename "$(dirname "$(dirname "$password")")")
    printf '%s.%s:%s\n' "$cell" "$role" "$(cat "$password")" >>"$WORK/credentials.txt"
done
cp "$WORK/credentials.txt" "$DIR/router/credentials.txt"

find "$DIR" -type d -exec chmod 700 {} +
find "$DIR" -type f -exec chmod 600 {} +
echo "make-certs.sh: CA, router (names: $SAN) and identities of ${CELLS# } ($ROLES) in $DIR"
