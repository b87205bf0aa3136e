"""Tests of the config declarations and their validation."""

from dataclasses import dataclass

import pytest

from avc_common.config import ConfigError, describe_range, param, replace, validate


@dataclass
class Example:
    gain: float = param(1.0, 'a gain', lo=0.0, hi=2.0)
    taps: int = param(32, 'a length [taps]', lo=1, hi=4096)
    kind: str = param('a', 'a kind', choices=('a', 'b'))
    flag: bool = param(False, 'a switch')


def test_defaults_validate():
    assert validate(Example()) == Example()


@pytest.mark.parametrize(('name', 'value', 'message'), [
    ('gain', 3.0, r"'gain' = 3.0 is outside the allowed range \[0.0, 2.0\]"),
    ('gain', float('nan'), 'must be finite'),
    ('taps', 1.5, 'must be an integer'),
    ('taps', 0, r'outside the allowed range \[1, 4096\]'),
    ('kind', 'c', "is not one of 'a', 'b'"),
    ('flag', 1, 'must be a bool'),
    ('gain', 'x', 'must be a number'),
])
def test_bad_values_are_refused_with_the_name_and_range(name, value, message):
    with pytest.raises(ConfigError, match=message):
        replace(Example(), **{name: value})


def test_unknown_parameter_and_range_text():
    with pytest.raises(ConfigError, match="unknown parameter 'nope'"):
        replace(Example(), nope=1)
    assert describe_range(Example.__dataclass_fields__['kind']) == "one of 'a', 'b'"
