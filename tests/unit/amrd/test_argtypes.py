"""amrctl's argument types (amrd.ctl.argtypes), shared by every verb: each refuses a bad word in one line
that says what to give, and the verbs use them (a bad number is a usage error, exit 2)."""
from __future__ import annotations

import argparse
import io

import pytest

from amrd.ctl import argtypes as at
from amrd.ctl.main import main


@pytest.mark.parametrize("fn, word, value", [
    (at.finite, "-1.5", -1.5), (at.positive, "2", 2.0), (at.nonnegative, "0", 0.0), (at.count, "3", 3),
    (at.port, "0", 0), (at.port, "65535", 65535), (at.robot, "lab-3.left", "lab-3.left"), (at.joint, "1", 1),
])
def test_good_words(fn, word, value):
    assert fn(word) == value


@pytest.mark.parametrize("fn, word, says", [
    (at.finite, "x", "expected a number"), (at.finite, "nan", "finite"), (at.positive, "0", "positive"),
    (at.positive, "inf", "finite"), (at.nonnegative, "-1", ">= 0"), (at.count, "0", ">= 1"),
    (at.count, "1.5", "whole number"), (at.port, "65536", "0..65535"), (at.port, "p", "port number"),
    (at.robot, "a/b", "one key chunk"), (at.robot, " a", "one key chunk"), (at.joint, "0", "1-based"),
    (at.joint, "one", "joint number"),
])
def test_bad_words_are_one_line_naming_them(fn, word, says):
    with pytest.raises(argparse.ArgumentTypeError) as e:
        fn(word)
    assert says in str(e.value) and word.strip() in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("argv, says", [
    (["jog", "0", "0.1"], "1-based"), (["home", "--rate", "-1"], "positive"), (["hz", "state", "--window", "0"], ">= 1"),
    (["echo", "state", "--duration", "0"], "positive"), (["foxglove", "--port", "70000"], "0..65535"),
    (["-r", "a*", "status"], "one key chunk"), (["--timeout", "nan", "status"], "finite"),
])
def test_the_verbs_use_them(argv, says, capsys):
    assert main(argv, out=io.StringIO(), err=io.StringIO()) == 2
    assert says in capsys.readouterr().err
