"""A machine run's file sink: the run folder of cosim.loop, with the machine's outputs as measured.

A machine that serves no controlled outputs leaves z unmeasured: each trial file's ``z``/``e_z``
columns are null, the ``z_*`` metrics None and ``z_measured`` false, in the manifest's ``measured``
entry of the trial too — as a measured file without z is recorded by ``cosim step`` (cosim.manual),
so resume, compare and export read both alike.
"""

from __future__ import annotations

from ..loop import _FileSink


class MachineSink(_FileSink):
    """Trials from a machine (cosim.machine.plant.MachinePlant): z recorded as measured or not."""

    def __init__(self, recipe, prepared, *args, **kwargs):
        super().__init__(recipe, prepared, *args, **kwargs)
        self.z_measured = bool(getattr(prepared.plant, "z_measured", True))
        self.folder.manifest.setdefault("measured", {})

    def trial(self, k, t, signals, metrics, outputs=None):
        from .. import results, watchdog
        from ..manual import _logged, _null_z

        # the writer thread saves the manifest: it is idle (all landed) before the manifest is touched here
        self.writer.flush()
        if self.z_measured:
            self.folder.manifest["measured"][str(k)] = {"source": "machine"}
            return super().trial(k, t, signals, metrics, outputs)
        row = results.judged_row(metrics[-1], False, False, True)
        data = _null_z(results.encode_trial(k, t, signals, outputs, names=self.columns))
        with watchdog.deferred():      # as _FileSink.trial: on disk and recorded, or neither
            self.folder.manifest["measured"][str(k)] = {"source": "machine", "z_measured": False}
            self.writer.trial(k, data, row)
            if self.logger is not None:
                self._log(k, t, signals, _logged(row), signals["e"])

    def relog(self, state):
        if self.z_measured:
            return super().relog(state)
        from ..manual import _logged

        if self.logger is None:
            return
        for k, stored in enumerate(state.signals):
            self._log(k, stored["time"], stored, _logged(state.metrics[k]), stored["e"])
