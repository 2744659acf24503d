"""Docstring examples run as tests."""

import doctest

import pytest

import quadlab.linear
import quadlab.model
import quadlab.vehicle


@pytest.mark.parametrize("module", [quadlab.vehicle, quadlab.model, quadlab.linear])
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0


def _python_blocks(path):
    import re
    from pathlib import Path

    text = Path(path).read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_python_examples_run(capsys):
    from pathlib import Path

    readme = Path(__file__).resolve().parents[1] / "README.md"
    blocks = _python_blocks(readme)
    assert blocks
    for code in blocks:
        exec(compile(code, str(readme), "exec"), {})
    assert "x/U3" in capsys.readouterr().out
