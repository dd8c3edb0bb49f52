# SPDX-License-Identifier: GPL-3.0-or-later
"""Extract Skeleton and Rig Selected from the UI: the extractor runs in a worker thread while a
modal handler keeps the viewport live, shows progress in the status bar and stops on Esc.

Invoked from a button (a window exists), the operator reads the scans, starts the worker
and returns RUNNING_MODAL; each timer tick updates the progress; when the worker is done
the results are written on the main thread (one undo step). Esc sets the cancel flag, the
extractor raises Cancelled within a second, and nothing has been written. Called from a
script or headless (`bpy.ops.object.slice_rig_auto()`, no window), it runs blocking."""

from __future__ import annotations

import threading
import traceback

import bpy

from ..core.errors import Cancelled, SliceRigError
from . import steps

class Worker:
    """A steps.Job's compute phase in a daemon thread; `error` holds what it raised."""

    def __init__(self, job: steps.Job):
        self.job = job
        self.error: BaseException | None = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="slice_rig", daemon=True)

    def _run(self) -> None:
        try:
            self.job.compute(cancel=self.stop.is_set)
        except BaseException as ex:  # noqa: BLE001 - reported on the main thread
            self.error = ex

    def start(self) -> None:
        self.thread.start()

    def cancel(self) -> None:
        self.stop.set()

    @property
    def done(self) -> bool:
        return not self.thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        self.thread.join(timeout)


class RunsInBackground:
    """Mixin for the two operators that extract: subclasses set RIG (Rig Selected: True)."""

    RIG = False
    TICK = 0.1  # seconds between progress updates

    def execute(self, context):
        settings = context.scene.slice_rig
        return steps.run(self, context, lambda progress: steps.run_job(
            context, steps.candidates(context), settings, progress, self.RIG))

    def invoke(self, context, event):
        if context.window is None or bpy.app.background:
            return self.execute(context)
        try:
            job = steps.Job(context, steps.candidates(context), context.scene.slice_rig, self.RIG)
        except SliceRigError as ex:
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}
        self._worker = Worker(job)
        self._names = [s.name for s in job.scans]
        steps.BUSY.update(self._names)
        wm = context.window_manager
        self._timer = wm.event_timer_add(self.TICK, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 1000)
        self._status(context)
        self._worker.start()
        return {"RUNNING_MODAL"}

    def _status(self, context) -> None:
        """Status bar and progress, touched only when what they show changes (each change
        redraws the window, which costs seconds of CPU on software-drawn displays)."""
        job = self._worker.job
        verb = "rigging" if self.RIG else "extracting"
        text = f"Slice Rig: {verb} {job.names} ... {100 * job.fraction:.0f}%   Esc: cancel"
        if self._worker.stop.is_set():
            text = "Slice Rig: cancelling ..."
        shown = (text, int(1000 * job.fraction))
        if shown == getattr(self, "_shown", None):
            return
        self._shown = shown
        context.workspace.status_text_set(text)
        context.window_manager.progress_update(shown[1])

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self._worker.cancel()
            self._status(context)
            return {"RUNNING_MODAL"}
        if event.type == "TIMER":
            if self._worker.done:
                return self._finish(context)
            self._status(context)
        return {"PASS_THROUGH"}

    def _cleanup(self, context) -> None:
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        steps.BUSY.difference_update(self._names)
        for area in context.screen.areas if context.screen else ():
            area.tag_redraw()  # the sidebar's buttons are greyed out while busy: redraw them now

    def _finish(self, context):
        self._cleanup(context)
        error = self._worker.error
        if isinstance(error, Cancelled):
            self.report({"WARNING"}, "Cancelled: nothing was changed")
            return {"CANCELLED"}
        if isinstance(error, SliceRigError):
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if error is not None:
            traceback.print_exception(error)
            self.report({"ERROR"}, f"Slice Rig failed ({type(error).__name__}: {error}); nothing was changed")
            return {"CANCELLED"}
        return steps.run(self, context, lambda progress: self._worker.job.write(context))

    def cancel(self, context):
        """Blender ends the modal itself (file load, window closed): stop and wait."""
        self._worker.cancel()
        self._worker.join(5.0)
        self._cleanup(context)
