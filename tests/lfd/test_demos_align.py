"""Demo loading and checks, DTW alignment."""

import numpy as np
import pytest

from robocell.data import RAIL_P01_DIR
from robocell.lfd.align import align_demos, resample_demos, time_grid, warp_onto
from robocell.lfd.demos import checked_demo, checked_demos, demos_from_arrays, load_demo_csv, load_demo_dir, task_dirs
from robocell.lfd.errors import DemonstrationError, InputError, RobocellError


def test_vendored_rail_data_loads_with_expected_counts():
    counts = {p.name: len(load_demo_dir(p)) for p in task_dirs(RAIL_P01_DIR)}
    assert counts == {"pressing": 6, "pushing": 6, "reaching": 6, "writing": 3}
    demo = load_demo_csv(RAIL_P01_DIR / "reaching" / "p01_d01.csv")
    assert demo.positions.shape == (577, 3)
    assert demo.times[0] == 0.0 and np.all(np.diff(demo.times) > 0)
    assert (RAIL_P01_DIR / "README.md").read_text().count("Rana") >= 1


def test_csv_round_trip(tmp_path):
    t = np.linspace(0, 1, 7)
    y = np.column_stack([t, t**2, -t])
    path = tmp_path / "d.csv"
    np.savetxt(path, np.column_stack([t, y, np.ones_like(t)]), delimiter=",", header="t,x,y,z,extra", comments="")
    demo = load_demo_csv(path)
    np.testing.assert_allclose(demo.times, t)
    np.testing.assert_allclose(demo.positions, y)
    assert demo.name == "d"


@pytest.mark.parametrize(
    "times, positions, field, fragment",
    [
        ([0, 1, 1], [[0], [1], [2]], "times", "strictly increasing"),
        ([0, 2, 1], [[0], [1], [2]], "times", "times[2] = 1.0"),
        ([0, 1, 2], [[0], [np.nan], [2]], "positions", "positions[1]"),
        ([0, np.inf, 2], [[0], [1], [2]], "times", "times[1]"),
        ([0, 1, 2], [[0, 1], [1, 1]], "positions", "shape"),
        ([0], [[0]], "times", "at least 2"),
    ],
)
def test_bad_demo_names_field_and_value(times, positions, field, fragment):
    with pytest.raises(DemonstrationError) as info:
        checked_demo(times, positions, "bad")
    assert info.value.field == field
    assert fragment in str(info.value) and "'bad'" in str(info.value)
    assert isinstance(info.value, RobocellError) and isinstance(info.value, ValueError)


def test_too_few_and_mismatched_demos():
    one = checked_demo([0, 1], [[0, 0], [1, 1]])
    with pytest.raises(DemonstrationError, match="at least 2 demonstrations, got 1"):
        checked_demos([one])
    with pytest.raises(DemonstrationError, match="mismatched dimensions"):
        checked_demos([one, checked_demo([0, 1], [[0, 0, 0], [1, 1, 1]])])
    with pytest.raises(DemonstrationError, match="2 time arrays but 1 position"):
        demos_from_arrays([[0, 1], [0, 1]], [[[0], [1]]])


def test_missing_column_and_empty_directory(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text("t,x,y\n0,1,2\n1,2,3\n")
    with pytest.raises(DemonstrationError, match=r"missing column\(s\) \['z'\]"):
        load_demo_csv(path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DemonstrationError, match="no \\*.csv"):
        load_demo_dir(tmp_path / "empty")
    path.write_text("t,x,y,z\n0,1,2,3\n1,a,3,4\n")
    with pytest.raises(DemonstrationError, match=":3: not a numeric row"):
        load_demo_csv(path)


@pytest.mark.parametrize("row, count", [("0,0.1,0.2", 3), ("1,0.1,0.2,0.3,9,9", 6)])
def test_a_row_shorter_or_longer_than_the_header_is_refused(tmp_path, row, count):
    path = tmp_path / "d.csv"
    path.write_text(f"t,x,y,z\n0,1,2,3\n{row}\n2,2,3,4\n")
    expected = f":3: the row has {count} values where the header has 4 columns"
    with pytest.raises(DemonstrationError, match=expected) as info:
        load_demo_csv(path)
    assert (info.value.field, info.value.value) == ("row", 3)


def test_time_grid_rejects_bad_arguments():
    np.testing.assert_allclose(time_grid(2.0, 5), [0, 0.5, 1, 1.5, 2])
    for duration, n in ((0.0, 5), (np.nan, 5), (1.0, 1), (1.0, 2.5)):
        with pytest.raises(InputError):
            time_grid(duration, n)


def _curve(phase):
    return np.column_stack([np.sin(2 * np.pi * phase), np.cos(np.pi * phase), phase**2])


def test_dtw_undoes_a_known_time_warp():
    # Demos are one curve traversed with different monotone timings (warp slopes within [0.6, 1.4], inside
    # the step pattern's slope constraint) and durations: after DTW onto the reference every aligned demo
    # must coincide with the reference's linear resampling.
    demos = []
    for m, (amplitude, duration) in enumerate(((0.0, 4.0), (0.4, 5.0), (-0.4, 3.0), (0.25, 4.5))):
        t = np.linspace(0.0, duration, 400)
        s = t / duration
        demos.append(checked_demo(t, _curve(s + amplitude * np.sin(2 * np.pi * s) / (2 * np.pi)), f"d{m}"))
    aligned = align_demos(demos, n_points=60, reference=0)
    assert aligned.positions.shape == (4, 60, 3)
    assert aligned.duration == pytest.approx(4.0)
    reference = _curve(aligned.times / 4.0)
    assert np.max(np.abs(aligned.positions - reference[None])) < 0.05
    # Linear resampling cannot undo the warp: the comparison shows DTW does the work.
    assert np.max(np.abs(resample_demos(demos, 60).positions - reference[None])) > 0.2


def test_warp_of_identical_signals_is_identity():
    x = _curve(np.linspace(0, 1, 50))
    np.testing.assert_allclose(warp_onto(x, x), x)


def test_reference_index_is_checked():
    demos = [checked_demo([0, 1, 2], [[0], [1], [2]]), checked_demo([0, 1, 2], [[0], [1], [3]])]
    with pytest.raises(InputError, match="reference"):
        align_demos(demos, reference=5)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"step_pattern": "foo"}, "step_pattern"),
        ({"dtw_samples": 0}, "dtw_samples"),
        ({"dtw_samples": 1}, "dtw_samples"),
    ],
)
def test_alignment_options_are_checked_by_name(options, field):
    # dtw's own ValueError, an IndexError, and (dtw_samples=1) every demo silently made constant, before.
    demos = [checked_demo([0, 1, 2], [[0], [1], [2]]), checked_demo([0, 1, 2], [[0], [1], [3]])]
    with pytest.raises(InputError) as err:
        align_demos(demos, **options)
    assert (err.value.field, err.value.value) == (field, next(iter(options.values())))


def test_what_is_not_a_demo_and_a_bad_limit_are_refused_by_name():
    with pytest.raises(DemonstrationError) as err:
        checked_demos([np.zeros((5, 3)), np.zeros((5, 3))])
    assert (err.value.field, err.value.value) == ("demos[0]", "ndarray")
    for limit in (0, -1, 1.5, True):
        with pytest.raises(DemonstrationError) as err:
            load_demo_dir(RAIL_P01_DIR / "reaching", limit=limit)
        assert err.value.field == "limit"
    assert len(load_demo_dir(RAIL_P01_DIR / "reaching", limit=2)) == 2


def test_gmr_and_a_dense_plan_refuse_query_times_that_are_not_finite():
    from robocell.lfd.gmm import gmr
    from robocell.lfd.mpgpr import condition_batch
    from robocell.lfd.skill import learn_skill

    skill, _ = learn_skill(
        load_demo_dir(RAIL_P01_DIR / "reaching", limit=3), n_components=2, optimise_hyperparameters=False
    )
    for call in (
        lambda: gmr(skill.prior.gmm, [0.5, np.nan]),
        lambda: condition_batch(skill.prior, [np.inf], [1.0], [[0.6, 0.0, 0.2]]),
    ):
        with pytest.raises(InputError) as err:
            call()
        assert err.value.field == "query_times"
