"""pcavoid.text's shared helpers: one_line in its two forms (a part of a line, a task's
``Type: message``) and the terminal table."""

from __future__ import annotations

from pcavoid.runs.task import MAX_MESSAGE, task_error
from pcavoid.text import one_line, table


def test_one_line_typed_takes_every_line() -> None:
    err = ValueError(" first \n\n second\tpart \nthird")
    assert one_line(err) == "first"
    assert one_line(err, None, typed=True) == "ValueError: first second\tpart third"
    assert one_line(KeyError(), None, typed=True) == "KeyError"  # no message: the type alone
    assert one_line(ValueError("x" * 20), None, 10, typed=True) == "ValueError: xxxxxxx..."


def test_a_task_error_is_typed_whole_and_cut() -> None:
    assert task_error(OSError("disk\nfull")) == "OSError: disk full"
    long = task_error(RuntimeError("y" * 1000))
    assert long == "RuntimeError: " + "y" * (MAX_MESSAGE - 3) + "..."


def test_table_aligns_and_makes_names_printable() -> None:
    text = table(["name", "n"], [["a\x1b[31m", "1"], ["bb", "10"]], right=[False, True])
    assert text.splitlines() == ["name        n", "---------  --", "a\\x1b[31m   1", "bb         10"]
