"""The docs say what the code does: limits, key expressions, error codes, links, the plain-Zenoh example."""

from __future__ import annotations

import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

from robocell.lfd.errors import RobocellError
from robocell.schemas import RecoveryRequest, TrainRequest, ViaPoint
from robocell.schemas import errors as _wire_errors  # noqa: F401  (registers the wire errors as subclasses)
from robocell.schemas.limits import limits_table
from robocell.services.zenoh_session import Keys
from tests.helpers import rail_demonstrations, running_stack

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PROTOCOL = DOCS / "protocol.md"
EXAMPLE = DOCS / "examples" / "plain_zenoh_recover.py"
README_MAX_BYTES = 10_240


def test_every_limit_is_in_the_protocol_doc_with_its_value():
    rows = {
        line.split("|")[1].strip(" `"): line.split("|")[2].strip(" `")
        for line in PROTOCOL.read_text().splitlines()
        if line.startswith("| `")
    }
    for name, value, _description in limits_table():
        shown = f"{value:,}" if isinstance(value, int) else str(value)
        assert rows.get(name) == shown, (
            f"docs/protocol.md Limits table: {name} should read {shown}, reads {rows.get(name)}"
        )


def test_the_readme_is_a_front_door_of_at_most_10_kb():
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes; move depth into docs/ (limit {README_MAX_BYTES})"


#: Members of Keys that are not key expressions of their own: the prefix, subscription patterns, parsers.
NOT_KEYS = {"root", "all_demos", "everything", "relative", "chunks"}


def key_expressions() -> list[str]:
    """Every key expression Keys builds, with ``<parameter>`` placeholders (``<cell>`` for the cell id)."""
    keys = Keys("<cell>")
    expressions = []
    for name, member in vars(Keys).items():
        if name.startswith("_") or name.startswith("parse_") or name in NOT_KEYS:
            continue
        if isinstance(member, property):
            expressions.append(getattr(keys, name))
        elif inspect.isfunction(member):
            parameters = list(inspect.signature(member).parameters)[1:]
            expressions.append(member(keys, *(f"<{p}>" for p in parameters)))
    return expressions


def test_every_key_expression_is_in_the_protocol_doc():
    expressions = key_expressions()
    assert "robocell/<cell>/recovery/plan" in expressions and "robocell/<cell>/demos/<skill>/<demo_id>" in expressions
    text = PROTOCOL.read_text()
    for expression in expressions:
        assert f"`{expression}`" in text, f"docs/protocol.md does not list the key expression {expression}"


def _subclasses(cls):
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


def test_every_error_code_is_in_the_protocol_doc():
    documented = set(re.findall(r"^\| `([a-z_]+)` \|", PROTOCOL.read_text(), re.M))
    codes = {RobocellError.code} | {cls.code for cls in _subclasses(RobocellError)}
    assert codes, "no error classes found"
    missing = codes - documented
    assert not missing, f"docs/protocol.md Error codes table lacks {sorted(missing)}"


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown page: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    headings = re.findall(r"^#+ (.+)$", text, re.M)
    return {re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-") for heading in headings}


def test_every_relative_link_of_the_docs_resolves():
    pages = [README, *sorted(DOCS.rglob("*.md"))]
    for page in pages:
        for target, anchor in re.findall(r"\]\(([^)#\s]*)(?:#([^)\s]*))?\)", page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            linked = page.parent / target if target else page
            assert linked.exists(), f"{page.relative_to(ROOT)} links to missing {target}"
            if anchor and linked.suffix == ".md":
                assert anchor in _anchors(linked), f"{page.relative_to(ROOT)} links to missing #{anchor} of {target}"


def test_the_protocol_doc_shows_the_example_file_verbatim():
    assert f"```python\n{EXAMPLE.read_text()}```" in PROTOCOL.read_text(), (
        "docs/protocol.md must show docs/examples/plain_zenoh_recover.py exactly"
    )


@pytest.mark.slow
def test_the_plain_zenoh_example_gets_a_path_from_a_real_stack(tmp_path):
    """The example file, run as its own process with only zenoh and json, against the real services."""
    with running_stack(tmp_path, processes=False) as (stack, client):
        for demo in rail_demonstrations("reaching", limit=3):
            client.put_demo(demo)
        client.train(TrainRequest(skill="reaching", n_components=3, fit_hyperparameters=False))
        ok = subprocess.run(
            [sys.executable, str(EXAMPLE), stack.endpoint, "reaching"], capture_output=True, text=True, timeout=60
        )
        expected = client.recover(
            RecoveryRequest(skill="reaching", via_points=[ViaPoint(t=2.0, position=[0.62, 0.05, 0.25])], n_points=50)
        )
        refused = subprocess.run(
            [sys.executable, str(EXAMPLE), stack.endpoint, "unknown_skill"], capture_output=True, text=True, timeout=60
        )
    assert ok.returncode == 0, ok.stderr
    assert re.search(r"model v1, 50 points", ok.stdout), ok.stdout
    start, end = (
        list(map(float, re.findall(r"-?\d+\.\d+", part))) for part in ok.stdout.split("start")[1].split("end")
    )
    assert start == pytest.approx(expected.mean[0], abs=1e-3) and end == pytest.approx(expected.mean[-1], abs=1e-3)
    assert refused.returncode == 1
    assert '"code":"not_found"' in refused.stderr and '"field":"skill"' in refused.stderr, refused.stderr


def test_every_message_is_in_the_protocol_doc():
    text = PROTOCOL.read_text()
    names = sorted(path.stem for path in (ROOT / "schemas" / "json").glob("*.json"))
    assert "RecoveryRequest" in names
    missing = [name for name in names if f"`{name}`" not in text]
    assert not missing, f"docs/protocol.md Messages table lacks {missing}"


def test_every_installed_folder_is_in_the_docs_layout_table():
    # pyproject.toml maps robocell.<name> to a folder of the repository; each one has a row in docs/README.md.
    mapping = (ROOT / "pyproject.toml").read_text().split("[tool.setuptools.package-dir]")[1].split("\n[")[0]
    folders = re.findall(r'^"robocell(?:\.\w+)?" = "(\w+)"', mapping, re.M)
    assert "lfd" in folders and "services" in folders
    layout = (DOCS / "README.md").read_text()
    missing = [folder for folder in folders if f"| `{folder}/` |" not in layout]
    assert not missing, f"docs/README.md 'Where things are' lacks {missing}"
