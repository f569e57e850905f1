"""Time the terrain-map exports on a synthetic run.

    .venv/bin/python bench/mapping.py [N_POINTS] [N_KEYFRAMES] [--quick]

Prints seconds for: furrow's voxel downsampling (means + label majority vote) against
open3d's tensor ``voxel_down_sample`` on the same points and attributes (the baseline, which
averages labels), the PLY write and read, ground points from layers, the GeoJSON (WGS84) and
the report figures, plus the machine load. Defaults: 1,000,000 points, 5,000 keyframes.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from _common import parse_args

from furrow.config import VehicleConfig
from furrow.mapping import (
    MapLayers,
    ground_points_from_layers,
    read_ply,
    voxel_downsample,
    write_geojson,
    write_ply,
)

CLASSES = ("dirt_road", "gravel", "ploughed", "unploughed")


def _timed(label: str, fn, repeat: int = 1):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    print(f"{label:<52s} {best:8.3f} s")
    return out, best


def main(n_points: int = 1_000_000, k: int = 5_000) -> None:
    import open3d as o3d

    rng = np.random.default_rng(0)
    s = np.arange(k) * 0.06  # 0.5 m/s at 8.5 Hz
    xyz = np.column_stack([s, 2.0 * np.sin(s / 20.0), 0.01 * s])
    labels = np.array(CLASSES)[(s // 25).astype(int) % 4]
    layers = MapLayers(
        t_ns=np.arange(k, dtype=np.int64) * 117_647_059,
        position_xyz_m=xyz,
        label=labels,
        class_names=CLASSES,
        slip=rng.normal(0.004, 0.001, k),
        slip_std=np.full(k, 5e-4),
        f_r=rng.normal(0.08, 0.01, k),
        az_rms_m_s2=rng.normal(0.05, 0.01, k),
    )
    near = rng.integers(0, k, n_points)
    pts_xyz = xyz[near] + rng.normal(0, 0.4, (n_points, 3)) * [1, 1, 0.03]
    rgb = rng.integers(0, 256, (n_points, 3)).astype(np.uint8)
    pts, _ = _timed(
        f"ground points from layers ({n_points:,} pts)",
        lambda: ground_points_from_layers(pts_xyz, layers, rgb=rgb),
    )
    voxel = 0.05
    ours, t_ours = _timed(
        "furrow voxel_downsample (means + label vote)", lambda: voxel_downsample(pts, voxel), 3
    )
    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts.xyz_m))
    pc.point.colors = o3d.core.Tensor(pts.rgb_float().astype(np.float32))
    for name in ("slip", "f_r", "az_rms_m_s2"):
        pc.point[name] = o3d.core.Tensor(getattr(pts, name).astype(np.float32).reshape(-1, 1))
    pc.point["label"] = o3d.core.Tensor(pts.label.astype(np.float32).reshape(-1, 1))
    _, t_o3d = _timed(
        "open3d t voxel_down_sample (baseline, mean labels)", lambda: pc.voxel_down_sample(voxel), 3
    )
    print(f"{'  ratio furrow / open3d':<52s} {t_ours / t_o3d:8.2f}")
    print(f"{'  voxels':<52s} {len(ours):8d}")
    with tempfile.TemporaryDirectory() as tmp:
        out, _ = _timed(
            "write_ply (downsampled, binary)",
            lambda: write_ply(Path(tmp) / "m.ply", ours, CLASSES, voxel_size_m=None),
        )
        _timed("read_ply", lambda: read_ply(out.path))
        idx = np.arange(0, k - 1, 12)
        patches = pd.DataFrame(
            {
                "patch_id": np.arange(idx.size),
                "t_start_ns": layers.t_ns[idx],
                "t_end_ns": layers.t_ns[idx + 1],
                "centre_x_m": xyz[idx, 0],
                "centre_y_m": xyz[idx, 1],
                "yaw_rad": 0.0,
                "length_m": 0.7,
                "width_m": 0.7,
                "label": labels[idx],
                **{f"feature_{j}": rng.random(idx.size) for j in range(16)},
            }
        )
        _timed(
            f"write_geojson WGS84 ({k} keyframes, {len(patches)} patches)",
            lambda: write_geojson(tmp, layers, patches, (40.35, 18.17, 60.0)),
        )
    from furrow.mapping.plots import report_figures

    t = layers.t_ns
    _timed(
        "report_figures (6 figures, 150k points drawn)",
        lambda: report_figures(
            layers,
            points=ours,
            trajectories={"fused": (t, xyz)},
            reference=(t, xyz),
            vehicle=VehicleConfig(),
        ),
    )
    print(f"load average (1, 5, 15 min): {os.getloadavg()}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n_points", type=int, nargs="?", default=1_000_000)
    ap.add_argument("n_keyframes", type=int, nargs="?", default=5_000)
    args = parse_args(ap, {"n_points": 20_000, "n_keyframes": 500})
    main(args.n_points, args.n_keyframes)
