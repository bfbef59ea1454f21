"""Command outputs go to any path: missing folders are made."""

import json

from robocell.commands.output import prepare_output, write_json


def test_write_json_makes_missing_folders(tmp_path, capsys):
    target = tmp_path / "a" / "b" / "out.json"
    write_json(target, {"x": 1.5})
    assert json.loads(target.read_text()) == {"x": 1.5}
    write_json(tmp_path / "c" / "raw.json", '{"y": 2}', label="report:")
    assert json.loads((tmp_path / "c" / "raw.json").read_text()) == {"y": 2}
    assert "report:" in capsys.readouterr().out
    before = sorted(tmp_path.rglob("*"))
    write_json(None, {"ignored": True})  # no --json given: nothing written, nothing printed
    assert sorted(tmp_path.rglob("*")) == before and capsys.readouterr().out == ""
    assert prepare_output(tmp_path / "d" / "e.png").parent.is_dir()
