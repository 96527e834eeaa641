"""Long pure-numpy work (fitting, polygonizing) in a worker thread, and the
modal-operator plumbing around it, shared by the operators that need it.

Blender data is read before the thread starts and written after it ends,
both on the main thread; the thread only runs core code. In the UI the
operator is modal: a timer polls the job, the progress cursor and the status
bar follow it, Esc cancels (the job's progress callback raises
SlimCancelled). Scripts and `blender -b` run the job synchronously.
"""

from __future__ import annotations

import threading

import bpy
from bpy.props import BoolProperty

from ..core.errors import SlimCancelled

TIMER_SECONDS = 0.1


class WorkerJob:
    """One job in a worker thread; subclasses define compute(progress)."""

    thread_name = "slim-job"
    cancelled_message = "cancelled"

    def __init__(self):
        self.fraction, self.message = 0.0, "starting"
        self.cancel_requested = False
        self.result = None
        self.error: Exception | None = None
        self.thread = threading.Thread(target=self.run, name=self.thread_name, daemon=True)

    def compute(self, progress):
        raise NotImplementedError(f"{type(self).__name__} must define compute(progress)")

    def progress(self, fraction, message="") -> None:
        if self.cancel_requested:
            raise SlimCancelled(self.cancelled_message)
        self.fraction, self.message = float(fraction), str(message)

    def run(self) -> None:
        try:
            # self.progress is looked up now, so callers may wrap it first.
            self.result = self.compute(self.progress)
        except Exception as exc:  # handed to the main thread, which reports it
            self.error = exc

    @property
    def done(self) -> bool:
        return not self.thread.is_alive()


class ModalJobOperator:
    """Mixin for an Operator whose work is a WorkerJob. The operator defines
    `_start(context) -> WorkerJob | None` (reads Blender data, reports and
    returns None on bad input), `_finish(context, job) -> set` (writes the
    result) and `status_text(text) -> str` (the status-bar line).

    Scripts call it with EXEC_DEFAULT (synchronous) or INVOKE_DEFAULT
    (modal at once); menu and panel buttons set `dialog`, so the user sets
    the options in a dialog and its OK starts the modal job. No redo panel:
    a redo would re-run a long job synchronously, freezing the UI."""

    # Hidden flags (mixin annotations register like ExportHelper's filepath):
    # a menu or panel button sets `dialog`; `confirmed` carries the dialog's OK to execute().
    dialog: BoolProperty(default=False, options={'HIDDEN', 'SKIP_SAVE'})
    confirmed: BoolProperty(default=False, options={'HIDDEN', 'SKIP_SAVE'})

    _job: WorkerJob | None = None
    _timer = None

    def execute(self, context):
        if self.confirmed and not bpy.app.background:  # OK in invoke's dialog
            self.confirmed = False
            return self._start_modal(context)
        job = self._start(context)
        if job is None:
            return {'CANCELLED'}
        job.run()
        return self._finish(context, job)

    def invoke(self, context, _event):
        if bpy.app.background:
            return self.execute(context)
        if self.dialog:  # menus and panels: options first, then the modal job
            self.dialog = False
            self.prepare_dialog(context)
            self.confirmed = True
            return context.window_manager.invoke_props_dialog(self)
        return self._start_modal(context)

    def prepare_dialog(self, context) -> None:
        """Fill in defaults the dialog should show (e.g. from preferences)."""

    def _start_modal(self, context):
        job = self._start(context)
        if job is None:
            return {'CANCELLED'}
        self._job = job
        job.thread.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_SECONDS, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        self._status(context, "starting")
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel_requested = True
            self._status(context, "cancelling")
        if event.type != 'TIMER':
            return {'RUNNING_MODAL'} if job.cancel_requested else {'PASS_THROUGH'}
        if not job.done:
            context.window_manager.progress_update(int(100 * job.fraction))
            self._status(context, f"{100 * job.fraction:.0f}% {job.message}")
            return {'RUNNING_MODAL'}
        self._cleanup(context)
        return self._finish(context, job)

    def cancel(self, context):
        if self._job is not None:
            self._job.cancel_requested = True
            self._job.thread.join()
        self._cleanup(context)

    def _status(self, context, text) -> None:
        if context.workspace is not None:
            context.workspace.status_text_set(f"{self.status_text(text)} (Esc to cancel)")

    def _cleanup(self, context) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
