"""The examples in the package docstrings run and print what they claim."""

import doctest

import physalpaca


def test_package_docstring_examples() -> None:
    result = doctest.testmod(physalpaca, verbose=False)
    assert result.attempted >= 4
    assert result.failed == 0


def test_readme_python_snippets_run_as_written() -> None:
    """Every ```python block of the README runs, in order, in one namespace
    (as a reader pasting them into one session would)."""
    import pathlib
    import re

    readme = pathlib.Path(__file__).resolve().parent.parent / "README.md"
    blocks = re.findall(r"```python\n(.*?)```", readme.read_text(encoding="utf-8"), flags=re.S)
    assert len(blocks) >= 4
    namespace: dict = {}
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, f"README.md python block {i}", "exec"), namespace)
        except Exception as e:  # pragma: no cover - the message is the point
            raise AssertionError(f"README python block {i} failed: {e!r}\n{code}") from e
    assert namespace["ctl"].mode == "balance"


def test_state_doc_python_snippets_run_as_written() -> None:
    """docs/state.md: its Python block runs as written (pickle, state
    bytes, the refusal it shows)."""
    import pathlib
    import re

    doc = pathlib.Path(__file__).resolve().parent.parent / "docs" / "state.md"
    blocks = re.findall(r"```python\n(.*?)```", doc.read_text(encoding="utf-8"), flags=re.S)
    assert len(blocks) == 1
    namespace: dict = {}
    exec(compile(blocks[0], "docs/state.md python block", "exec"), namespace)
    assert namespace["other"].count == 100 and namespace["again"].count == 50
