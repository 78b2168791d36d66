"""The examples in the package docstrings run and print what they claim."""

import doctest

import physalpaca


def test_package_docstring_examples() -> None:
    result = doctest.testmod(physalpaca, verbose=False)
    assert result.attempted >= 4
    assert result.failed == 0
