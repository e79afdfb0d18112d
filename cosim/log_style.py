"""What the recording's views share: trial colours, entity-path parts and round tick values.

Used by cosim.log (the ILC tab, the heat map) and cosim.log_views (the 3-D path, the system's views),
so that neither imports the other for them."""
from __future__ import annotations

import colorsys
import functools
import math


def iteration_color(k: int, trials: int) -> list[int]:
    """From light to saturated blue as k grows, so the last trial stands out."""
    frac = k / max(1, trials - 1)
    r, g, b = colorsys.hls_to_rgb(0.6, 0.8 - 0.45 * frac, 0.4 + 0.5 * frac)
    return [int(255 * r), int(255 * g), int(255 * b)]


@functools.lru_cache(maxsize=4096)
def entity_part(name: str) -> str:
    """One entity-path part for an FMU variable name (``q[0]`` needs its brackets escaped)."""
    import rerun as rr

    return rr.escape_entity_path_part(name)


def round_ticks(lo: float, hi: float, most: int = 7) -> list[float]:
    """Round values in [lo, hi] (1, 2 or 5 times a power of ten apart), at most ``most`` of them."""
    span = hi - lo
    if not (span > 0 and math.isfinite(span)):   # a diverged trial's 1e305 spans are ticked at their ends
        return [v for v in ((lo,) if not span > 0 else (lo, hi)) if math.isfinite(v)] or [0.0]
    lowest = math.floor(math.log10(span / most)) - 1
    step = next(m * 10.0 ** e for e in range(lowest, lowest + 4) for m in (1, 2, 5)
                if span / (m * 10.0 ** e) <= most)
    first = math.ceil(lo / step - 1e-9)
    # twelve significant digits: 0.30000000000000004 is 0.3, and a span of 1e-300 keeps its ticks
    return [float(f"{(first + i) * step:.12g}") for i in range(int(math.floor(hi / step + 1e-9)) - first + 1)]
