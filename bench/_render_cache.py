"""Rendered stereo frames of a simulated run, kept on disk so that a change of the VO (or of
the wheel, current and GNSS models, which are made again in seconds) does not need a new
rendering (not a bench itself: tests/test_benches.py skips files starting with ``_``).

A run's frames are stored as the grey pairs the VO works on (the left image as
``cv2.cvtColor(RGB2GRAY)`` makes it: the VO's own :func:`furrow.estimation.stereo_frontend.to_grey`,
so its results are the same as on the rendered RGB), one compressed ``.npz`` per run, keyed
by the route (its whole model, settings included, hashed), the seed, the resolution and the
duration. Writing goes to a temporary name, then a rename.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from furrow.estimation.stereo_frontend import to_grey
from furrow.streams import StereoSequence

__all__ = ["VO_SOURCES", "cached_stereo", "render_key", "vo_code_key"]


VO_SOURCES = ("vo.py", "vo_refine.py", "vo_pnp.py", "stereo_frontend.py", "affine_track.py")
"""The files of furrow.estimation whose code makes the VO output (part of its cache key)."""


def vo_code_key(vo_config) -> str:
    """Hash of the VO's settings and of its source files (VO_SOURCES): a cached VO result is
    reused only while both are unchanged (the renders are kept apart, :func:`cached_stereo`)."""
    import json

    import furrow.estimation as est

    h = hashlib.sha256(json.dumps(vo_config.model_dump(), sort_keys=True).encode())
    for name in VO_SOURCES:
        h.update((Path(est.__file__).parent / name).read_bytes())
    return h.hexdigest()[:12]


def render_key(route, seed: int, resolution: tuple[int, int], duration_s: float | None) -> str:
    """File stem of a run's frames: preset name, seed, size, duration and a hash of the route
    model (segments, speed, settings), so a changed route never reuses old frames."""
    from furrow.sim import load_route

    r = load_route(route)
    h = hashlib.sha1(r.model_dump_json().encode()).hexdigest()[:10]
    dur = "" if duration_s is None else f"_{duration_s:g}s"
    return f"{r.name}_{seed}_{resolution[0]}x{resolution[1]}{dur}_{h}"


def cached_stereo(sim, route, seed: int, resolution, duration_s, cache: Path) -> StereoSequence:
    """The run's stereo sequence read from ``cache/renders/<key>.npz``, rendered and written
    there first when absent. ``sim`` is the :class:`furrow.sim.simulate.SimulatedRun` built
    with images (its stereo stream renders lazily)."""
    path = Path(cache) / "renders" / f"{render_key(route, seed, resolution, duration_s)}.npz"
    st = sim.run.stereo
    if not path.is_file():
        n = len(st)
        h, w = st.calibration.height, st.calibration.width
        left = np.empty((n, h, w), np.uint8)
        right = np.empty((n, h, w), np.uint8)
        for i, (_t, lft, rgt) in enumerate(st):
            left[i], right[i] = to_grey(lft), to_grey(rgt)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, t_ns=st.t_ns, left=left, right=right)
        os.replace(tmp, path)
    with np.load(path) as z:
        t_ns, left, right = z["t_ns"], z["left"], z["right"]
    if not np.array_equal(t_ns, st.t_ns):
        raise RuntimeError(f"{path}: cached frame times differ from the run's; delete the file")
    return StereoSequence(t_ns, st.calibration, lambda i: (left[i], right[i]))
