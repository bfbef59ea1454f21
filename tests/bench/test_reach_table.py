"""`robocell bench reach`'s table, plot and arguments on a small made-up result (the sweep itself runs the cell
and the leave-one-out benchmark: minutes, see docs/benchmarks.md)."""

from __future__ import annotations

import math

import pytest

from robocell.bench.reach import VARIANTS, plot_reach
from robocell.commands.bench_reach import format_cell, parse_fractions, parse_variants
from robocell.lfd.errors import InputError


def _summary(success: float, deviation: float, faults: dict) -> dict:
    return {
        "runs": 4,
        "success_rate": success,
        "mean_deviation_away_m": deviation,
        "max_band_excess_away_m": 2 * deviation,
        "min_workspace_margin_m": -0.016 if faults else 0.02,
        "faults": faults,
    }


def test_the_table_and_plot_show_every_variant_and_reference(tmp_path):
    fractions = (0.1, math.inf)
    cell = {
        "variants": {
            "default": [_summary(1.0, 0.004, {}), _summary(1.0, 0.005, {})],
            "gaussian": [_summary(1.0, 0.004, {}), _summary(0.75, 0.025, {"outside_workspace": 1})],
        },
        "mpgpr": _summary(1.0, 0.003, {}),
        "promp": _summary(0.5, 0.092, {"outside_workspace": 2}),
        "recording": {"digest": "454bb900b6d82e60" + "0" * 48},
        "via_spread": {"max_m": 5e-5, "scenarios_with_other_times": 0},
    }
    table = format_cell(fractions, cell)
    assert "454bb900b6d82e60" in table and "0.05 mm" in table
    assert "mpgpr_pc default" in table and "mpgpr_pc gaussian" in table
    assert "faults mpgpr_pc gaussian inf: outside_workspace 1" in table and "faults promp: outside_workspace 2" in table
    assert "-16.0" in table  # the workspace margin of a path that left the workspace
    adapt = {name: {"reaching": {"M": 6, "mpgpr": 11.8, "mpgpr_pc": [8.2, 5.0]}} for name in cell["variants"]}
    png = plot_reach(tmp_path / "reach.png", fractions, adapt, cell)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_arguments_name_the_option():
    assert parse_variants("default,gaussian") == {"default": VARIANTS["default"], "gaussian": VARIANTS["gaussian"]}
    for text in ("", "default,default", "wide"):
        with pytest.raises(InputError) as err:
            parse_variants(text)
        assert err.value.field == "--variants"
    assert parse_fractions("0.1,inf") == (0.1, math.inf)
    with pytest.raises(InputError) as err:
        parse_fractions("0.1,-1")
    assert err.value.field == "--fractions"
