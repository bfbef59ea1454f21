"""The commands' comma-separated options (robocell.commands.options)."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from robocell.commands.options import comma_names, comma_numbers
from robocell.lfd.errors import InputError

NAMES = ("mpgpr", "promp", "kmp")


def test_names_are_read_in_order_with_blanks_ignored():
    assert comma_names(" promp, mpgpr,,", "--methods", NAMES) == ("promp", "mpgpr")
    assert comma_names("kmp,kmp", "--methods", NAMES, once=False) == ("kmp", "kmp")


@pytest.mark.parametrize("text", ["", " , ", "mpgpr,rrt", "kmp,kmp"])
def test_an_empty_list_an_unknown_or_a_repeated_name_is_refused_by_option(text):
    with pytest.raises(InputError) as err:
        comma_names(text, "--methods", NAMES)
    assert err.value.field == "--methods" and err.value.value == text
    assert "mpgpr, promp, kmp once each" in str(err.value) and repr(text) in str(err.value)


def test_numbers_are_converted_and_checked():
    assert comma_numbers("1, 3,5", "--via", "positive integers", int, lambda n: n >= 1) == (1, 3, 5)
    assert comma_numbers("0.2,inf", "--fractions", "positive numbers", float, lambda v: v > 0) == (0.2, math.inf)


@pytest.mark.parametrize("text", ["", "1,x", "1.5", "0,2", "-1"])
def test_a_word_a_wrong_kind_or_a_refused_number_names_the_option(text):
    with pytest.raises(InputError) as err:
        comma_numbers(text, "--via", "positive integers", int, lambda n: n >= 1)
    assert err.value.field == "--via" and err.value.value == text
    assert "--via must be positive integers separated by commas" in str(err.value)


def test_nan_is_not_a_positive_fraction():
    with pytest.raises(InputError):
        comma_numbers("0.1,nan", "--fractions", "positive numbers", float, lambda v: v > 0)


@given(st.text(alphabet=st.sampled_from([*"mpgrokx, 0"]), max_size=20))
def test_any_text_gives_allowed_names_or_an_error_naming_the_option(text):
    try:
        names = comma_names(text, "--methods", NAMES)
    except InputError as exc:
        assert exc.field == "--methods" and exc.value == text
    else:
        assert names and set(names) <= set(NAMES) and len(set(names)) == len(names)
        assert ",".join(names) == ",".join(part.strip() for part in text.split(",") if part.strip())
