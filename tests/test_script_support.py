"""The scripts' shared parts: a measurement in a child process, one-line errors."""

import os

import pytest

from graph_estimation.errors import GraphEstimationError, InvalidLog
from graph_estimation.script_support import machine_line, run_in_child, script_main


def _square(x):
    return x * x


def _bad_input():
    raise InvalidLog("no such file", stream="x")


def _bug():
    raise ValueError("a bug")


def _dies():
    os._exit(3)


def test_a_child_returns_its_result_or_says_what_went_wrong():
    """A child that raised or died had left the parent waiting on its queue for ever."""
    assert run_in_child(_square, 7) == 49
    with pytest.raises(GraphEstimationError, match="^stream 'x': no such file$"):
        run_in_child(_bad_input)
    with pytest.raises(RuntimeError, match="ValueError: a bug"):
        run_in_child(_bug)
    with pytest.raises(GraphEstimationError, match=r"ended without a result \(exit code 3\)"):
        run_in_child(_dies)


def test_script_main_gives_one_line_and_exit_2_for_bad_input(capsys):
    with pytest.raises(SystemExit) as info:
        script_main(_bad_input, "bench")
    assert info.value.code == 2
    assert capsys.readouterr().err == "bench: error: stream 'x': no such file\n"
    with pytest.raises(SystemExit) as info:
        script_main(lambda: None, "bench")
    assert info.value.code == 0
    with pytest.raises(ValueError):  # a bug keeps its traceback
        script_main(_bug, "bench")


def test_machine_line_says_where_and_when():
    line = machine_line()
    assert line.startswith("measured ") and "CPUs, load average" in line and "ratios" in line
