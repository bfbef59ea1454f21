"""The README's Limits table says what schemas.limits enforces."""

from pathlib import Path

from robocell.schemas.limits import limits_table

README = Path(__file__).resolve().parents[1] / "README.md"


def test_every_limit_is_in_the_readme_with_its_value():
    rows = {
        line.split("|")[1].strip(" `"): line.split("|")[2].strip(" `")
        for line in README.read_text().splitlines()
        if line.startswith("| `")
    }
    for name, value, _description in limits_table():
        shown = f"{value:,}" if isinstance(value, int) else str(value)
        assert rows.get(name) == shown, f"README Limits table: {name} should read {shown}, reads {rows.get(name)}"
