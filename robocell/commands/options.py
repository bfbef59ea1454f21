"""Reading the commands' comma-separated options (``--methods mpgpr,promp``, ``--via 1,3,5``) and name options
(``--skill``): one place, so every such option is read and refused the same way (an InputError naming the
option and its text)."""

from __future__ import annotations

from collections.abc import Callable, Iterable

from robocell.lfd.errors import InputError
from robocell.schemas.limits import is_name


def name_option(text: str, option: str) -> str:
    """``text`` when it is a name as the messages take it (schemas.limits.NAME_PATTERN: skills, demo ids,
    robots); else an InputError (field ``option``), before any message is built from it."""
    if not is_name(text):
        raise InputError(
            f"{option} must be 1-64 letters, digits, '_', '.' or '-', starting with a letter or digit; got {text!r}",
            field=option,
            value=text,
        )
    return text


def comma_names(text: str, option: str, allowed: Iterable[str], once: bool = True) -> tuple[str, ...]:
    """The names in ``text`` (comma-separated, blanks ignored), each one of ``allowed``; with ``once`` each at
    most once. Raises InputError (field ``option``) for an empty list or any other name."""
    allowed = tuple(allowed)
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    repeated = once and len(set(names)) != len(names)
    if not names or repeated or any(name not in allowed for name in names):
        each = " once each" if once else ""
        raise InputError(
            f"{option} must name some of {', '.join(allowed)}{each}; got {text!r}", field=option, value=text
        )
    return names


def comma_numbers(
    text: str, option: str, what: str, convert: Callable[[str], float] = float, valid=lambda value: True
) -> tuple:
    """The numbers in ``text`` (comma-separated, blanks ignored), each read by ``convert`` and passing
    ``valid``. Raises InputError (field ``option``, saying they must be ``what``) for an empty list, a word
    ``convert`` refuses or a number ``valid`` refuses."""
    try:
        values = tuple(convert(value) for value in text.split(",") if value.strip())
    except ValueError:
        values = ()
    if not values or not all(valid(value) for value in values):
        raise InputError(f"{option} must be {what} separated by commas, got {text!r}", field=option, value=text)
    return values
