"""Every project exception crosses a process boundary whole: pickled and unpickled with
its message and fields (a worker's error mode I keeps its power-cycle instruction)."""

from __future__ import annotations

import inspect
import pickle

import pytest

import kb.errors
import movemaster.errors
import vision.appearance
import vision.errors
from movemaster.errors import CommunicationTimeout, ControllerError, ProtocolError
from movemaster.outfiles import OutputFileError
from tools.campaign.journal import JournalError
from tools.rundir import RunDirBusyError
from vision.appearance import AmbiguousObjectError
from vision.errors import CameraTimeout


def _classes(module: object) -> list[type[BaseException]]:
    return [c for _, c in inspect.getmembers(module, inspect.isclass)
            if issubclass(c, BaseException) and c.__module__ == module.__name__]


def _example(cls: type[BaseException]) -> BaseException:
    if issubclass(cls, ControllerError):
        return cls("error mode I: power-cycle the drive unit", code=1, history=("> ER", "< 1"))
    if issubclass(cls, CommunicationTimeout):
        return cls("no reply", command="WH", partial=b"+1", history=("> WH",))
    if issubclass(cls, ProtocolError):
        return cls("bad line", line=b"x,y", history=("< x,y",))
    if issubclass(cls, movemaster.errors.MovemasterError):
        return cls("message", history=("> NT",))
    if issubclass(cls, CameraTimeout):
        return cls("no frame", source="camera1")
    if issubclass(cls, AmbiguousObjectError):
        return cls("two candidates", candidates=("a", "b"))
    return cls("message")


CLASSES = sorted({c for m in (movemaster.errors, vision.errors, vision.appearance, kb.errors) for c in _classes(m)}
                 | {JournalError, RunDirBusyError}, key=lambda c: c.__qualname__)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_every_project_exception_pickles_with_its_fields(cls: type[BaseException]) -> None:
    exc = _example(cls)
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is cls and str(back) == str(exc) and back.args == exc.args
    assert vars(back) == vars(exc)


def test_error_mode_one_keeps_its_code_and_instruction_across_pickle() -> None:
    exc = ControllerError("error mode I (hardware): power-cycle the drive unit", code=1, history=("> ER", "< 1"))
    back = pickle.loads(pickle.dumps(exc))
    assert back.fatal and back.code == 1 and "power-cycle" in str(back) and "< 1" in str(back)


def test_an_output_file_error_pickles_as_an_oserror_with_its_file() -> None:
    exc = OutputFileError(40, "x is a symbolic link", "x")
    back = pickle.loads(pickle.dumps(exc))
    assert isinstance(back, OutputFileError) and back.filename == "x" and back.errno == 40
