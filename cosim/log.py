"""rerun logging of an ILC run — the only module that imports rerun.

Layout of a recording:

- ``reference/y/<c>``, ``reference/z/<c>``: r and the desired controlled output z_d, once.
- ``trial/<signal>/<c>/<k>``: signal (y, z, u, e) of channel c in trial k, sent in bulk with
  ``send_columns`` on the ``time`` timeline (seconds in the trial) and the ``iteration`` timeline
  (= k), styled once as static.
- ``metrics/<name>``: one scalar per trial on the ``iteration`` timeline.
- ``overview/log10_rms``: bar chart of the controlled error's log10 RMS per trial so far, and
  ``overview/error_map``: log10|e| over (iteration x time); both static, so they show on any timeline.

The blueprint is declared once: one time-series view per signal with the reference beside it,
then the metrics, the overview bar chart and the error map.
"""

from __future__ import annotations

import colorsys
from pathlib import Path

import numpy as np

_MAP_COLUMNS = 512         # the error map keeps at most this many time columns (max-pooled)
_SIGNAL_TITLES = {"y": "y: measured output", "z": "z: controlled output", "u": "u: ILC input",
                  "e": "e: learning error r - y", "r": "r: reference"}


def _iteration_color(k: int, trials: int) -> list[int]:
    """From light to saturated blue as k grows, so the last trial stands out."""
    frac = k / max(1, trials - 1)
    r, g, b = colorsys.hls_to_rgb(0.6, 0.8 - 0.45 * frac, 0.4 + 0.5 * frac)
    return [int(255 * r), int(255 * g), int(255 * b)]


def _pool_columns(row: np.ndarray) -> np.ndarray:
    n = len(row)
    if n <= _MAP_COLUMNS:
        return row
    edges = np.linspace(0, n, _MAP_COLUMNS + 1).astype(int)
    return np.maximum.reduceat(row, edges[:-1])


class RerunLog:
    """Write one run to a rerun recording: a file, a spawned viewer or a running viewer.

    Parameters
    ----------
    application : str
        Application id shown in the viewer (the run's name).
    path : Path, optional
        Save to this ``.rrd`` file.
    spawn : bool
        Stream to a newly spawned viewer.
    connect : str, optional
        Stream to a running viewer at this gRPC URL (e.g. ``rerun+http://127.0.0.1:9876/proxy``).
    signals : sequence of str
        Which of r, y, z, u, e to log per trial.
    trials : int
        Number of planned trials (for colours and the error map).
    error_map : bool
        Log the log10|e| overview.
    """

    def __init__(self, application: str, *, path: Path | None = None, spawn: bool = False,
                 connect: str | None = None, signals=("r", "y", "z", "u", "e"), trials: int = 1,
                 error_map: bool = True, recording_id: str | None = None):
        import rerun as rr
        import rerun.blueprint as rrb

        self._rr = rr
        self.signals = [s for s in signals if s != "r"]
        self.log_reference = "r" in signals
        self.trials = trials
        self.error_map = error_map
        self.rec = rr.RecordingStream(application, recording_id=recording_id)
        views = []
        for s in self.signals:
            contents = [f"/trial/{s}/**"] + ([f"/reference/{s}/**"] if self.log_reference and s in "yz" else [])
            views.append(rrb.TimeSeriesView(name=_SIGNAL_TITLES[s], origin="/", contents=contents))
        side = [rrb.TimeSeriesView(name="metrics per iteration (iteration timeline)", origin="/metrics"),
                rrb.BarChartView(name="log10 RMS of z error per trial", origin="/overview/log10_rms")]
        if error_map:
            side.append(rrb.TensorView(name="log10|e| over (iteration x time)", origin="/overview/error_map"))
        blueprint = rrb.Blueprint(
            rrb.Horizontal(rrb.Grid(*views), rrb.Vertical(*side), column_shares=[3, 2]),
            rrb.TimePanel(timeline="time"), collapse_panels=False)
        if path is not None:
            self.rec.save(str(path), default_blueprint=blueprint)
        elif spawn:
            self.rec.spawn(default_blueprint=blueprint)
        elif connect:
            self.rec.connect_grpc(connect, default_blueprint=blueprint)
        else:
            raise ValueError("RerunLog needs a path, spawn=True or a connect URL")
        self.rec.set_log_time_enabled(False)
        self._map_rows: list[np.ndarray] = []
        self._map_logged = 0
        self._rms_history: list[float] = []

    def log_reference_signal(self, time: np.ndarray, r: np.ndarray, z_desired: np.ndarray | None = None) -> None:
        """Log r (beside y) and the desired controlled output z_d (beside z) once: they are the
        same in every trial."""
        if not self.log_reference:
            return
        rr = self._rr
        for name, values in (("y", r), ("z", r if z_desired is None else z_desired)):
            for c in range(values.shape[1]):
                path = f"reference/{name}/{c}"
                self.rec.send_columns(path, indexes=[rr.TimeColumn("time", duration=time)],
                                      columns=rr.Scalars.columns(scalars=values[:, c]))
                label = "r" if name == "y" else "z_d"
                self.rec.log(path, rr.SeriesLines(colors=[[120, 120, 120]], names=[f"{label} {c}"], widths=[2.0]),
                             static=True)

    def log_trial(self, k: int, time: np.ndarray, signals: dict[str, np.ndarray], metrics: dict[str, float],
                  error_for_map: np.ndarray) -> None:
        """Log trial k: its signals (each ``(N, channels)``), its metrics, and the overview."""
        rr = self._rr
        n = len(time)
        indexes = [rr.TimeColumn("time", duration=time),
                   rr.TimeColumn("iteration", sequence=np.full(n, k, dtype=np.int64))]
        color = _iteration_color(k, self.trials)
        for s in self.signals:
            values = signals[s]
            for c in range(values.shape[1]):
                label = str(c)
                path = f"trial/{s}/{label}/{k}"
                self.rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values[:, c]))
                self.rec.log(path, rr.SeriesLines(colors=[color], names=[f"{s} {label} k={k}"]), static=True)
        self.rec.set_time("iteration", sequence=k)
        for name, value in metrics.items():
            # "e_rms[0]" -> "e_rms_ch0": brackets would need escaping in an entity path
            self.rec.log(f"metrics/{name.replace('[', '_ch').replace(']', '')}", rr.Scalars(float(value)))
        rms = float(metrics.get("z_rms", np.nan))
        self._rms_history.append(np.log10(rms) if rms > 0 else -16.0)
        # The growing map is re-logged only now and then (and at the end), so the file stays small and
        # logging stays a small share of the run.
        stride = max(1, self.trials // 5)
        if self.error_map:
            magnitude = np.max(np.abs(error_for_map), axis=1)
            self._map_rows.append(np.log10(_pool_columns(magnitude) + 1e-16).astype(np.float32))
        if k % stride == 0 or k == self.trials - 1:
            self._log_overview()

    def _log_overview(self) -> None:
        rr = self._rr
        self.rec.log("overview/log10_rms", rr.BarChart(np.array(self._rms_history)), static=True)
        if self.error_map:
            self.rec.log("overview/error_map", rr.Tensor(np.vstack(self._map_rows), dim_names=["iteration", "time"]),
                         static=True)
        self._map_logged = len(self._rms_history)

    def close(self) -> None:
        if len(self._rms_history) > self._map_logged:
            self._log_overview()   # a run that stopped early still shows its whole overview
        self.rec.flush()
        self.rec.disconnect()


def log_sweep(path: Path, application: str, points, stats: list[dict]) -> None:
    """A sweep's recording: per point, on the ``iteration`` timeline, the 2-norm (31) and the spread
    of the controlled error at the evaluation time across runs (mean, mean +- one standard deviation)."""
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream(f"{application}-sweep")
    blueprint = rrb.Blueprint(rrb.Vertical(rrb.TimeSeriesView(name="||eps_k||_2 per point", origin="/norm2"),
                                           rrb.TimeSeriesView(name="eps_k(t): mean +- std across runs",
                                                              origin="/spread")),
                              rrb.TimePanel(timeline="iteration"))
    rec.save(str(path), default_blueprint=blueprint)
    rec.set_log_time_enabled(False)
    for p in points:
        rows = [row for row in stats if row["point"] == p.index]
        if not rows:
            continue
        name = f"p{p.index:03d}"
        k = np.array([row["trial"] for row in rows], dtype=np.int64)
        mean = np.array([row["mean_eps"] for row in rows])
        std = np.sqrt(np.array([row["var_eps"] for row in rows]))
        index = [rr.TimeColumn("iteration", sequence=k)]
        rec.send_columns(f"norm2/{name}", indexes=index,
                         columns=rr.Scalars.columns(scalars=np.array([row["norm2"] for row in rows])))
        rec.log(f"norm2/{name}", rr.SeriesLines(names=[p.label]), static=True)
        for part, values in (("mean", mean), ("plus", mean + std), ("minus", mean - std)):
            rec.send_columns(f"spread/{name}/{part}", indexes=index, columns=rr.Scalars.columns(scalars=values))
            rec.log(f"spread/{name}/{part}", rr.SeriesLines(names=[f"{p.label} {part}"]), static=True)
    rec.flush()
    rec.disconnect()
