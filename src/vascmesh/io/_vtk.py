"""Running VTK readers so that their complaints become one ReadError, not console noise."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def captured_vtk_errors():
    """Collect VTK's error and warning text instead of printing it.

    Yields ``(messages, sink)``: ``sink.GetOutput()`` holds what VTK reported while
    the block ran; ``messages`` receives it on exit.  Global warning display is
    forced on meanwhile (another caller may have turned it off, which would hide
    errors from the sink) and restored afterwards.
    """
    # only vtkCommonCore: ``import vtk`` loads every VTK module (0.5 s)
    from vtkmodules import vtkCommonCore as vtk

    sink = vtk.vtkStringOutputWindow()
    previous = vtk.vtkOutputWindow.GetInstance()
    previous.Register(None)
    vtk.vtkOutputWindow.SetInstance(sink)
    display = vtk.vtkObject.GetGlobalWarningDisplay()
    vtk.vtkObject.GlobalWarningDisplayOn()
    # VTK 9 also logs every error to stderr through vtkLogger; silence it meanwhile.
    verbosity = vtk.vtkLogger.GetCurrentVerbosityCutoff()
    vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_OFF)
    messages: list[str] = []
    try:
        yield messages, sink
    finally:
        text = sink.GetOutput()
        if text:
            messages.append(text)
        vtk.vtkLogger.SetStderrVerbosity(verbosity)
        vtk.vtkObject.SetGlobalWarningDisplay(display)
        vtk.vtkOutputWindow.SetInstance(previous)
        previous.UnRegister(None)
