"""Optional dependencies: a missing one is named with its extra (what a fresh process imports:
tests/system/test_extras_imports.py)."""
import pytest

from amrd.extras import MissingExtra, require


def test_missing_extra_names_the_pip_command():
    with pytest.raises(MissingExtra) as e:
        require("no_such_module_xyz", "hil", "the HIL plant")
    msg = str(e.value)
    assert "pip install 'amrd[hil]'" in msg and "the HIL plant" in msg and "\n" not in msg
