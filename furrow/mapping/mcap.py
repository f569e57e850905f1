"""A run's results as an MCAP file in Foxglove's schemas, on the source log's clock.

``results.mcap`` plays back in Foxglove beside the source bag (both carry the log's own
timestamps), or alone with ``with_source`` (the left camera's images copied in). It is written
from the files of a run output folder, so ``furrow run`` and ``furrow export mcap OUT_DIR``
share one path, through Foxglove's own Python SDK (``foxglove-sdk``, MIT) and its schemas:

=====================  ======================  ================================================
topic                  schema                  messages
=====================  ======================  ================================================
``/tf``                foxglove.FrameTransforms  one per keyframe: world -> base_link (fused
                                               path), base_link -> camera (the rig's mount)
``/furrow/pose``       foxglove.PoseInFrame    one per keyframe, the fused pose in ``world``
``/furrow/paths/<p>``  foxglove.PosesInFrame   one per path at the first keyframe: ``fused``,
                                               ``vo``, ``wheel``, ``reference`` (where present)
``/furrow/fix``        foxglove.LocationFix    one per keyframe, the fused position in WGS84
                                               with its covariance (georeferenced runs only)
``/furrow/state``      JSON                    one per keyframe: speed, roll, pitch, travel
                                               reduction with its sigmas and 2-sigma band,
                                               slip_eq22, f_r, a_z, label
``/furrow/patches``    foxglove.SceneUpdate    one per patch at its end: a cube coloured by
                                               class, its label and travel reduction as text
``/furrow/terrain``    foxglove.PointCloud     one: x, y, z, rgb, label, slip, f_r
``/furrow/map``        foxglove.Grid           one: the far-range class and confidence rasters
``/camera/left/...``   foxglove.CompressedImage  with ``with_source``: every left image
=====================  ======================  ================================================

Beside it, ``foxglove_layout.json`` (Foxglove's layout format: import it with "Import layout"):
a 3D panel on the paths and patches, a Map panel on the fixes, a Plot of the travel reduction
with its 2-sigma band and, when the images are in the file, the camera.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.errors import ReaderError
from furrow.io.atomic import atomic_path, atomic_write_text
from furrow.io.geodesy import enu_to_lla
from furrow.io.results import PATHS, Results, load
from furrow.io.trajectory import Trajectory
from furrow.mapping.farrange import TAB10  # class colours, as the GeoTIFF colour table

__all__ = [
    "LAYOUT_FILE",
    "MCAP_FILE",
    "McapFiles",
    "TOPICS",
    "foxglove_layout",
    "write_results_mcap",
]

log = logging.getLogger(__name__)

MCAP_FILE = "results.mcap"
LAYOUT_FILE = "foxglove_layout.json"
WORLD, BODY, CAMERA = "world", "base_link", "camera"
IMAGE_TOPIC = "/camera/left/compressed"

TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/furrow/pose": "foxglove.PoseInFrame",
    **{f"/furrow/paths/{name}": "foxglove.PosesInFrame" for name in PATHS},
    "/furrow/fix": "foxglove.LocationFix",
    "/furrow/state": "furrow.State",
    "/furrow/patches": "foxglove.SceneUpdate",
    "/furrow/terrain": "foxglove.PointCloud",
    "/furrow/map": "foxglove.Grid",
    IMAGE_TOPIC: "foxglove.CompressedImage",
}
"""Every topic results.mcap may hold and its schema name (``furrow.State`` is JSON)."""

STATE_FIELDS = {
    "speed_m_s": "speed_m_s",
    "roll_deg": "roll_rad",
    "pitch_deg": "pitch_rad",
    "travel_reduction": "travel_reduction",
    "travel_reduction_std": "travel_reduction_std",
    "travel_reduction_std_stat": "travel_reduction_std_stat",
    "travel_reduction_std_sys": "travel_reduction_std_sys",
    "slip_eq22": "slip_eq22",
    "f_r": "fr",
    "az_rms_m_s2": "az_rms_m_s2",
}
"""/furrow/state field -> states.csv column (angles go from rad to deg)."""

STATE_SCHEMA = {
    "title": "furrow.State",
    "description": "furrow's smoothed state at a keyframe (fractions: 0.05 = 5 %)",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer", "description": "keyframe time on the log's clock (ns)"},
        **{k: {"type": ["number", "null"]} for k in STATE_FIELDS},
        "travel_reduction_lo2": {"type": ["number", "null"], "description": "S - 2 sigma"},
        "travel_reduction_hi2": {"type": ["number", "null"], "description": "S + 2 sigma"},
        "label": {"type": ["string", "null"], "description": "terrain class of the patch"},
    },
}


@dataclass
class McapFiles:
    """What :func:`write_results_mcap` wrote: the file, the layout and messages per topic."""

    mcap: Path
    layout: Path
    counts: dict[str, int] = field(default_factory=dict)


def _time(t_ns: int) -> Any:
    from foxglove.messages import Timestamp

    t_ns = int(t_ns)
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _pose(p: Sequence[float], q_wxyz: Sequence[float]) -> Any:
    from foxglove.messages import Pose, Quaternion, Vector3

    return Pose(
        position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=Quaternion(
            x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])
        ),
    )


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _read_json(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as err:
        raise ReaderError(f"{path}: not valid JSON ({err}); rerun `furrow run`") from None


def _origin(res: Results) -> tuple[np.ndarray | None, float]:
    """The geodetic origin (lat, lon, alt) of the world frame and its yaw (deg, the world's x
    axis from east), as the GeoJSON map was made with, or (None, 0) for a run that is not
    georeferenced."""
    head = (_read_json(res.out_dir / "terrain_map.geojson") or {}).get("furrow", {})
    if head.get("geodetic_origin_lla") is not None:
        return np.asarray(head["geodetic_origin_lla"], float), float(head.get("local_yaw_deg", 0))
    mcfg = res.config.map
    if mcfg.geodetic_origin_lla is not None:
        return np.asarray(mcfg.geodetic_origin_lla, float), float(mcfg.local_yaw_deg)
    return None, 0.0


def _class_names(res: Results) -> list[str]:
    """The class names in index order, as the PLY's sidecar gives them (else the labels seen)."""
    meta = _read_json(res.out_dir / "terrain_map.meta.json")
    if meta:
        names = meta.get("class_names", {})
        return [names[k] for k in sorted(names, key=int) if int(k) >= 0]
    column = _label_column(res.states)
    return sorted({str(v) for v in res.states[column].dropna()}) if column else []


def _colour(label: Any, class_names: Sequence[str], alpha: float = 1.0) -> Any:
    from foxglove.messages import Color

    try:
        r, g, b = TAB10[list(class_names).index(str(label)) % len(TAB10)]
    except ValueError:
        r, g, b = 160, 160, 160
    return Color(r=r / 255, g=g / 255, b=b / 255, a=alpha)


def _label_column(df: pd.DataFrame) -> str | None:
    for c in ("predicted_label", "label"):
        if c in df.columns and df[c].notna().any():
            return c
    return None


def _state_messages(states: pd.DataFrame) -> list[dict[str, Any]]:
    """One /furrow/state message per keyframe (NaN becomes null; angles in degrees)."""
    n = len(states)
    cols = {
        k: states[c].to_numpy(float) if c in states else np.full(n, np.nan)
        for k, c in STATE_FIELDS.items()
    }
    for k in [k for k in cols if k.endswith("_deg")]:
        cols[k] = np.degrees(cols[k])
    s, sd = cols["travel_reduction"], cols["travel_reduction_std"]
    cols["travel_reduction_lo2"], cols["travel_reduction_hi2"] = s - 2 * sd, s + 2 * sd
    frame = pd.DataFrame(cols).astype(object)
    frame = frame.where(np.isfinite(frame.to_numpy(float)), None)
    frame.insert(0, "t_ns", states["t_ns"].to_numpy(np.int64).tolist())
    lab = _label_column(states)
    labels = states[lab].astype(object) if lab else pd.Series([None] * n)
    frame["label"] = pd.Series([None if pd.isna(v) else str(v) for v in labels], dtype=object)
    return frame.to_dict("records")


def _location_fixes(states: pd.DataFrame, origin: np.ndarray, yaw_deg: float) -> list[Any]:
    """The fused positions as LocationFix messages: world -> ENU (the local yaw) -> WGS84,
    and the world covariance rotated into ENU."""
    from foxglove.messages import LocationFix, LocationFixPositionCovarianceType

    xyz = states[["x_m", "y_m", "z_m"]].to_numpy(float)
    y = math.radians(yaw_deg)
    R = np.array([[math.cos(y), -math.sin(y), 0.0], [math.sin(y), math.cos(y), 0.0], [0, 0, 1]])
    lla = enu_to_lla(xyz @ R.T, origin)
    names = ("xx", "xy", "xz", "yy", "yz", "zz")
    S = np.full((len(states), 3, 3), np.nan)
    if all(f"pos_cov_{n}_m2" in states for n in names):
        c = states[[f"pos_cov_{n}_m2" for n in names]].to_numpy(float)
        S = c[:, [[0, 1, 2], [1, 3, 4], [2, 4, 5]]]
    S = R @ S @ R.T  # world -> ENU
    known = np.isfinite(S).all(axis=(1, 2))
    out = []
    for i, t in enumerate(states["t_ns"].to_numpy(np.int64)):
        cov, kind = [0.0] * 9, LocationFixPositionCovarianceType.Unknown
        if known[i]:
            cov, kind = S[i].reshape(-1).tolist(), LocationFixPositionCovarianceType.Known
        out.append(
            LocationFix(
                timestamp=_time(t),
                frame_id=BODY,
                latitude=float(lla[i, 0]),
                longitude=float(lla[i, 1]),
                altitude=float(lla[i, 2]),
                position_covariance=cov,
                position_covariance_type=kind,
            )
        )
    return out


def _patch_updates(patches: pd.DataFrame, class_names: Sequence[str]) -> list[tuple[int, Any]]:
    """One SceneUpdate per patch at its end time: a 0.7 x 0.7 m cube on its centre, coloured by
    class, and its label and travel reduction as a billboard text above it."""
    from foxglove.messages import CubePrimitive, SceneEntity, SceneUpdate, TextPrimitive, Vector3

    lab = _label_column(patches)
    out = []
    for _, row in patches.iterrows():
        x, y = float(row["centre_x_m"]), float(row["centre_y_m"])
        z = _num(row.get("centre_z_m")) or 0.0
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        label = None if lab is None or pd.isna(row[lab]) else str(row[lab])
        yaw = _num(row.get("yaw_rad")) or 0.0
        q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        s = _num(row.get("travel_reduction"))
        text = (
            f"{label or 'unlabelled'}\nS {100 * s:.1f} %"
            if s is not None
            else label or "unlabelled"
        )
        t_end = int(row["t_end_ns"])
        entity = SceneEntity(
            timestamp=_time(t_end),
            frame_id=WORLD,
            id=f"patch-{int(row['patch_id'])}",
            cubes=[
                CubePrimitive(
                    pose=_pose([x, y, z], q),
                    size=Vector3(x=0.7, y=0.7, z=0.05),
                    color=_colour(label, class_names, 0.6),
                )
            ],
            texts=[
                TextPrimitive(
                    pose=_pose([x, y, z + 0.3], [1, 0, 0, 0]),
                    billboard=True,
                    font_size=12.0,
                    scale_invariant=True,
                    color=_colour(label, class_names),
                    text=text,
                )
            ],
        )
        out.append((t_end, SceneUpdate(entities=[entity])))
    return out


def _point_cloud(ply: Path, t_ns: int) -> Any:
    """The stitched terrain points as one PointCloud: x, y, z (float32), red, green, blue,
    alpha (uint8), label (int32, -1 unlabelled), slip, f_r (float32, NaN where unknown)."""
    from foxglove.messages import (
        PackedElementField,
        PackedElementFieldNumericType,
        PointCloud,
    )

    from furrow.mapping.ply import read_ply

    pts, _ = read_ply(ply)
    n = len(pts)
    dt = np.dtype(
        [
            ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
            ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1"),
            ("label", "<i4"), ("slip", "<f4"), ("f_r", "<f4"),
        ]
    )  # fmt: skip
    rec = np.zeros(n, dt)
    rec["x"], rec["y"], rec["z"] = pts.xyz_m.T.astype(np.float32)
    rgb = np.clip(np.rint(pts.rgb_float() * 255), 0, 255).astype(np.uint8)
    rec["red"], rec["green"], rec["blue"], rec["alpha"] = rgb[:, 0], rgb[:, 1], rgb[:, 2], 255
    rec["label"] = -1 if pts.label is None else pts.label
    rec["slip"] = np.nan if pts.slip is None else pts.slip
    rec["f_r"] = np.nan if pts.f_r is None else pts.f_r
    T = PackedElementFieldNumericType
    kinds = {"<f4": T.Float32, "|u1": T.Uint8, "<i4": T.Int32}
    fields = [
        PackedElementField(name=name, offset=dt.fields[name][1], type=kinds[dt.fields[name][0].str])
        for name in dt.names
    ]
    return PointCloud(
        timestamp=_time(t_ns),
        frame_id=WORLD,
        pose=_pose([0, 0, 0], [1, 0, 0, 0]),
        point_stride=dt.itemsize,
        fields=fields,
        data=rec.tobytes(),
    )


def _grid(out_dir: Path, origin: np.ndarray | None, yaw_deg: float, t_ns: int) -> Any | None:
    """The class (uint8, 255 unseen) and confidence (float32) rasters as one Grid in the world
    frame. A UTM raster's corner and columns are taken through WGS84 into the world, so the
    grid sits where the map is (the UTM scale factor, < 0.1 %, is left out)."""
    import rasterio
    from foxglove.messages import (
        Grid,
        PackedElementField,
        PackedElementFieldNumericType,
        Vector2,
    )

    cls_p, conf_p = out_dir / "map_class.tif", out_dir / "map_confidence.tif"
    if not cls_p.is_file():
        return None
    with rasterio.open(cls_p) as src:
        cls, tr, crs = src.read(1), src.transform, src.crs
    conf = np.full(cls.shape, np.nan, np.float32)
    if conf_p.is_file():
        with rasterio.open(conf_p) as src:
            conf = src.read(1).astype(np.float32)
    ny, nx = cls.shape
    cell = float(tr.a)
    # Foxglove's grid: row 0 at the pose's origin, +y up; the raster's row 0 is the north edge
    corners = np.array([[0.0, ny], [nx, ny]])  # (col, row) of the south-west and south-east
    xy = np.array([tr @ (c, r) for c, r in corners])
    if crs is not None:
        if origin is None:
            return None
        from pyproj import Transformer

        from furrow.io.geodesy import lla_to_enu

        lon, lat = Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(
            xy[:, 0], xy[:, 1]
        )
        enu = lla_to_enu(np.column_stack([lat, lon, np.full(2, origin[2])]), origin)
        y = math.radians(yaw_deg)
        Rt = np.array([[math.cos(y), math.sin(y)], [-math.sin(y), math.cos(y)]])  # ENU -> world
        xy = enu[:, :2] @ Rt.T
    ang = math.atan2(xy[1, 1] - xy[0, 1], xy[1, 0] - xy[0, 0])
    rec = np.zeros((ny, nx), np.dtype([("class", "u1"), ("confidence", "<f4")]))
    rec["class"], rec["confidence"] = cls[::-1], conf[::-1]
    T = PackedElementFieldNumericType
    return Grid(
        timestamp=_time(t_ns),
        frame_id=WORLD,
        pose=_pose([xy[0, 0], xy[0, 1], 0.0], [math.cos(ang / 2), 0, 0, math.sin(ang / 2)]),
        column_count=nx,
        cell_size=Vector2(x=cell, y=cell),
        row_stride=nx * rec.dtype.itemsize,
        cell_stride=rec.dtype.itemsize,
        fields=[
            PackedElementField(name="class", offset=0, type=T.Uint8),
            PackedElementField(name="confidence", offset=1, type=T.Float32),
        ],
        data=rec.tobytes(),
    )


def _source_stereo(res: Results):
    """The source log's stereo sequence (frames read on demand).

    Raises:
        ReaderError: the source log named in metrics.json is gone or has no stereo camera.
    """
    from furrow.io import read_run

    src = res.metrics.get("input")
    if not src or not Path(src).exists():
        raise ReaderError(
            f"{res.out_dir}: its source log {src or '(not recorded)'} is gone; give "
            "--with-source only while the log that `furrow run` read is in place"
        )
    stereo = read_run(Path(src), res.config).stereo
    if stereo is None:
        raise ReaderError(f"{src}: has no stereo camera; export without --with-source")
    return stereo


def _log_images(channel: Any, stereo) -> int:
    """Encode each left image as JPEG and log it as it is read (no frame is kept)."""
    import cv2
    from foxglove.messages import CompressedImage

    n = 0
    for t_ns, left, _ in stereo:
        ok, jpg = cv2.imencode(".jpg", left, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if ok:
            t = int(t_ns)
            msg = CompressedImage(
                timestamp=_time(t), frame_id=CAMERA, data=jpg.tobytes(), format="jpeg"
            )
            channel.log(msg, log_time=t)
            n += 1
    return n


def foxglove_layout(topics: Sequence[str]) -> dict[str, Any]:
    """A Foxglove layout over ``topics`` (those the file holds): a 3D panel following
    base_link with the paths and patches, a Map panel on the fixes, a Plot of the travel
    reduction with its 2-sigma band and, when images are in, the camera."""
    have = set(topics)
    three_d = {
        "followTf": BODY,
        "topics": {t: {"visible": True} for t in sorted(have) if t.startswith("/furrow/paths/")}
        | {
            t: {"visible": True}
            for t in ("/furrow/patches", "/furrow/terrain", "/furrow/map")
            if t in have
        },
    }
    plot = {
        "title": "travel reduction with its 2-sigma band",
        "paths": [
            {"value": f"/furrow/state.{f}", "enabled": True, "timestampMethod": "receiveTime"}
            for f in ("travel_reduction", "travel_reduction_lo2", "travel_reduction_hi2")
        ],
        "showLegend": True,
    }
    config: dict[str, Any] = {"3D!furrow": three_d, "Plot!furrow": plot}
    panes: list[str] = ["3D!furrow"]
    if "/furrow/fix" in have:
        config["map!furrow"] = {"layer": "map", "topicColors": {}, "disabledTopics": []}
        panes.append("map!furrow")
    right: list[str] = ["Plot!furrow"]
    if IMAGE_TOPIC in have:
        config["Image!furrow"] = {"imageMode": {"imageTopic": IMAGE_TOPIC}}
        right.append("Image!furrow")

    def split(ids: list[str], direction: str) -> Any:
        if len(ids) == 1:
            return ids[0]
        return {"first": ids[0], "second": split(ids[1:], direction), "direction": direction}

    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "first": split(panes, "column"),
            "second": split(right, "column"),
            "direction": "row",
        },
    }


def write_results_mcap(
    out: str | Path | Results, *, with_source: bool = False, path: str | Path | None = None
) -> McapFiles:
    """Write ``results.mcap`` (and ``foxglove_layout.json``) for the run output ``out`` (a
    folder, or its :class:`~furrow.io.results.Results`) from its files (module docstring:
    topics and schemas), on the log's clock.

    Raises:
        ReaderError: ``out`` is not a run output, or ``with_source`` and its log is gone.
        WriterError: the file cannot be written.
    """
    import foxglove
    from foxglove.channels import (
        CompressedImageChannel,
        FrameTransformsChannel,
        GridChannel,
        LocationFixChannel,
        PointCloudChannel,
        PoseInFrameChannel,
        PosesInFrameChannel,
        SceneUpdateChannel,
    )
    from foxglove.messages import FrameTransforms, PoseInFrame, PosesInFrame

    res = out if isinstance(out, Results) else load(out)
    target = Path(path) if path is not None else res.out_dir / MCAP_FILE
    states = res.states
    if states.empty:
        raise ReaderError(f"{res.out_dir}: states.csv has no keyframes; rerun `furrow run`")
    t = states["t_ns"].to_numpy(np.int64)
    t0 = int(t[0])
    origin, yaw = _origin(res)
    stereo = _source_stereo(res) if with_source else None  # refuse before writing anything
    counts: dict[str, int] = {}
    ctx = foxglove.Context()
    with atomic_path(target) as tmp:
        writer = foxglove.open_mcap(tmp, allow_overwrite=True, context=ctx)
        try:

            def log_all(channel: Any, topic: str, msgs: list[tuple[int, Any]]) -> None:
                for ts, m in msgs:
                    channel.log(m, log_time=int(ts))
                counts[topic] = len(msgs)

            fused = res.tracks["fused"]
            T_body_cam = res.config.sensors.T_body_cam()  # noqa: N806 (frame naming)
            mount = Trajectory.from_matrices(np.zeros(1, np.int64), T_body_cam[None])
            tf_msgs, pose_msgs = [], []
            for i, ti in enumerate(fused.t_ns.tolist()):
                p, q = fused.position_xyz_m[i], fused.quat_wxyz[i]
                tfs = [
                    _transform(ti, WORLD, BODY, p, q),
                    _transform(ti, BODY, CAMERA, mount.position_xyz_m[0], mount.quat_wxyz[0]),
                ]
                tf_msgs.append((ti, FrameTransforms(transforms=tfs)))
                pose = PoseInFrame(timestamp=_time(ti), frame_id=WORLD, pose=_pose(p, q))
                pose_msgs.append((ti, pose))
            log_all(FrameTransformsChannel("/tf", context=ctx), "/tf", tf_msgs)
            log_all(PoseInFrameChannel("/furrow/pose", context=ctx), "/furrow/pose", pose_msgs)
            for name, traj in res.tracks.items():
                if len(traj.t_ns) == 0:
                    continue
                poses = [
                    _pose(p, q) for p, q in zip(traj.position_xyz_m, traj.quat_wxyz, strict=True)
                ]
                topic = f"/furrow/paths/{name}"
                msg = PosesInFrame(timestamp=_time(t0), frame_id=WORLD, poses=poses)
                log_all(PosesInFrameChannel(topic, context=ctx), topic, [(t0, msg)])
            if origin is not None:
                fixes = _location_fixes(states, origin, yaw)
                log_all(
                    LocationFixChannel("/furrow/fix", context=ctx),
                    "/furrow/fix",
                    list(zip(t.tolist(), fixes, strict=True)),
                )
            state_ch = foxglove.Channel(
                "/furrow/state", schema=STATE_SCHEMA, message_encoding="json", context=ctx
            )
            log_all(state_ch, "/furrow/state", [(m["t_ns"], m) for m in _state_messages(states)])
            if len(res.patches):
                log_all(
                    SceneUpdateChannel("/furrow/patches", context=ctx),
                    "/furrow/patches",
                    _patch_updates(res.patches, _class_names(res)),
                )
            ply = res.out_dir / "terrain_map.ply"
            if ply.is_file():
                log_all(
                    PointCloudChannel("/furrow/terrain", context=ctx),
                    "/furrow/terrain",
                    [(t0, _point_cloud(ply, t0))],
                )
            grid = _grid(res.out_dir, origin, yaw, t0)
            if grid is not None:
                log_all(GridChannel("/furrow/map", context=ctx), "/furrow/map", [(t0, grid)])
            if stereo is not None:
                channel = CompressedImageChannel(IMAGE_TOPIC, context=ctx)
                counts[IMAGE_TOPIC] = _log_images(channel, stereo)
        finally:
            writer.close()
    layout = atomic_write_text(
        target.with_name(LAYOUT_FILE), json.dumps(foxglove_layout(list(counts)), indent=2) + "\n"
    )
    log.debug("%s: %s", target, ", ".join(f"{k} {v}" for k, v in counts.items()))
    return McapFiles(target, layout, counts)


def _transform(t_ns: int, parent: str, child: str, p: Sequence[float], q: Sequence[float]) -> Any:
    """A FrameTransform from ``parent`` to ``child`` (``q`` as w, x, y, z)."""
    from foxglove.messages import FrameTransform, Quaternion, Vector3

    return FrameTransform(
        timestamp=_time(t_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        rotation=Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])),
    )
