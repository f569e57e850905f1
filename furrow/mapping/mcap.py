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

from furrow.errors import DataError, ReaderError
from furrow.io.atomic import atomic_path, atomic_write_text
from furrow.io.geodesy import enu_to_lla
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
PATH_NAMES = {"fused": "trajectory_tum.txt", "vo": "vo_tum.txt", "wheel": "wheel_tum.txt"}
PATH_NAMES["reference"] = "reference_tum.txt"

TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/furrow/pose": "foxglove.PoseInFrame",
    **{f"/furrow/paths/{name}": "foxglove.PosesInFrame" for name in PATH_NAMES},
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


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


class _Output:
    """The files of one run output folder that the MCAP is made of."""

    def __init__(self, out_dir: Path) -> None:
        self.dir = out_dir
        states = out_dir / "states.csv"
        if (
            not out_dir.is_dir()
            or not states.is_file()
            or not (out_dir / PATH_NAMES["fused"]).is_file()
        ):
            raise ReaderError(
                f"{out_dir}: not a furrow run output (no states.csv / trajectory_tum.txt); "
                "give the folder that `furrow run --out` wrote"
            )
        self.states = pd.read_csv(states)
        self.metrics = self._json("metrics.json") or {}
        self.config = self._config()

    def _json(self, name: str) -> dict[str, Any] | None:
        p = self.dir / name
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except ValueError as err:
            raise ReaderError(f"{p}: not valid JSON ({err}); rerun `furrow run`") from None

    def _config(self):
        from furrow.config import FurrowConfig, load_config

        p = self.dir / "config.yaml"
        return load_config(p) if p.is_file() else FurrowConfig()

    def path(self, name: str):
        from furrow.io.trajectory import read_tum

        p = self.dir / PATH_NAMES[name]
        return read_tum(p) if p.is_file() else None

    def patches(self) -> pd.DataFrame | None:
        p = self.dir / "patches.csv"
        return pd.read_csv(p) if p.is_file() else None

    def origin(self) -> tuple[np.ndarray | None, float]:
        """The geodetic origin (lat, lon, alt) of the world frame and its yaw (deg, the
        world's x axis from east), or (None, 0) for a run that is not georeferenced."""
        g = self._json("terrain_map.geojson")
        head = (g or {}).get("furrow", {})
        if head.get("geodetic_origin_lla") is not None:
            return np.asarray(head["geodetic_origin_lla"], float), float(
                head.get("local_yaw_deg", 0.0)
            )
        mcfg = self.config.map
        if mcfg.geodetic_origin_lla is not None:
            return np.asarray(mcfg.geodetic_origin_lla, float), float(mcfg.local_yaw_deg)
        return None, 0.0

    def class_names(self) -> list[str]:
        meta = self._json("terrain_map.meta.json")
        if meta:
            names = meta.get("class_names", {})
            return [names[k] for k in sorted(names, key=int) if int(k) >= 0]
        labels = self.states.get("predicted_label", self.states.get("label"))
        return sorted({str(v) for v in labels.dropna()}) if labels is not None else []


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
    lab = _label_column(states)
    out = []
    cols = {
        k: (states[c].to_numpy(float) if c in states else None) for k, c in STATE_FIELDS.items()
    }
    for i, t in enumerate(states["t_ns"].to_numpy(np.int64)):
        m: dict[str, Any] = {"t_ns": int(t)}
        for k, a in cols.items():
            v = None if a is None else _num(a[i])
            m[k] = math.degrees(v) if v is not None and k.endswith("_deg") else v
        s, sd = m["travel_reduction"], m["travel_reduction_std"]
        both = s is not None and sd is not None
        m["travel_reduction_lo2"] = s - 2 * sd if both else None
        m["travel_reduction_hi2"] = s + 2 * sd if both else None
        m["label"] = None if lab is None or pd.isna(states[lab].iat[i]) else str(states[lab].iat[i])
        out.append(m)
    return out


def _location_fixes(states: pd.DataFrame, origin: np.ndarray, yaw_deg: float) -> list[Any]:
    """The fused positions as LocationFix messages: world -> ENU (the local yaw) -> WGS84,
    and the world covariance rotated into ENU."""
    from foxglove.messages import LocationFix, LocationFixPositionCovarianceType

    xyz = states[["x_m", "y_m", "z_m"]].to_numpy(float)
    y = math.radians(yaw_deg)
    R = np.array([[math.cos(y), -math.sin(y), 0.0], [math.sin(y), math.cos(y), 0.0], [0, 0, 1]])
    lla = enu_to_lla(xyz @ R.T, origin)
    names = ("xx", "xy", "xz", "yy", "yz", "zz")
    have = all(f"pos_cov_{n}_m2" in states for n in names)
    out = []
    for i, t in enumerate(states["t_ns"].to_numpy(np.int64)):
        cov, kind = [0.0] * 9, LocationFixPositionCovarianceType.Unknown
        if have:
            c = [float(states[f"pos_cov_{n}_m2"].iat[i]) for n in names]
            S = np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])
            if np.isfinite(S).all():
                cov, kind = (
                    (R @ S @ R.T).reshape(-1).tolist(),
                    LocationFixPositionCovarianceType.Known,
                )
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
    cx, cy = _centre_columns(patches)
    out = []
    for i in range(len(patches)):
        row = patches.iloc[i]
        x, y = float(row[cx]), float(row[cy])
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


def _centre_columns(patches: pd.DataFrame) -> tuple[str, str]:
    if "centre_x_m" in patches and "centre_y_m" in patches:
        return "centre_x_m", "centre_y_m"
    raise DataError(
        f"patches.csv has no patch centre columns (centre_x_m, centre_y_m); columns: "
        f"{', '.join(patches.columns[:12])}...; rerun `furrow run`"
    )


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


def _grid(out: _Output, origin: np.ndarray | None, yaw_deg: float, t_ns: int) -> Any | None:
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

    cls_p, conf_p = out.dir / "map_class.tif", out.dir / "map_confidence.tif"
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


def _camera_images(out: _Output) -> list[tuple[int, Any]]:
    """The source log's left images as CompressedImage (JPEG), and the body -> camera mount.

    Raises:
        ReaderError: the source log named in metrics.json is gone or has no stereo camera.
    """
    import cv2
    from foxglove.messages import CompressedImage

    from furrow.io import read_run

    src = out.metrics.get("input")
    if not src or not Path(src).exists():
        raise ReaderError(
            f"{out.dir}: its source log {src or '(not recorded)'} is gone; give --with-source "
            "only while the log that `furrow run` read is in place"
        )
    run = read_run(Path(src), out.config)
    if run.stereo is None:
        raise ReaderError(f"{src}: has no stereo camera; export without --with-source")
    msgs = []
    for i, (_, left, _) in zip(range(len(run.stereo)), run.stereo, strict=False):
        t = int(run.stereo.t_ns[i])
        ok, jpg = cv2.imencode(".jpg", left, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if ok:
            msgs.append(
                (
                    t,
                    CompressedImage(
                        timestamp=_time(t), frame_id=CAMERA, data=jpg.tobytes(), format="jpeg"
                    ),
                )
            )
    return msgs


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
    out_dir: str | Path, *, with_source: bool = False, path: str | Path | None = None
) -> McapFiles:
    """Write ``results.mcap`` (and ``foxglove_layout.json``) for the run output ``out_dir``
    from its files (module docstring: topics and schemas), on the log's clock.

    Raises:
        ReaderError: ``out_dir`` is not a run output, or ``with_source`` and its log is gone.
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
    from foxglove.messages import FrameTransform, FrameTransforms, PoseInFrame, PosesInFrame

    out = _Output(Path(out_dir))
    target = Path(path) if path is not None else out.dir / MCAP_FILE
    states = out.states
    if states.empty:
        raise ReaderError(f"{out.dir}: states.csv has no keyframes; rerun `furrow run`")
    t = states["t_ns"].to_numpy(np.int64)
    t0 = int(t[0])
    origin, yaw = out.origin()
    images = _camera_images(out) if with_source else []
    counts: dict[str, int] = {}
    ctx = foxglove.Context()
    with atomic_path(target) as tmp:
        writer = foxglove.open_mcap(tmp, allow_overwrite=True, context=ctx)
        try:

            def log_all(channel: Any, topic: str, msgs: list[tuple[int, Any]]) -> None:
                for ts, m in msgs:
                    channel.log(m, log_time=int(ts))
                counts[topic] = len(msgs)

            fused = out.path("fused")
            T_body_cam = out.config.sensors.T_body_cam()  # noqa: N806 (frame naming)
            mount = (T_body_cam[:3, 3], _quat_wxyz(T_body_cam[:3, :3]))
            tf_msgs, pose_msgs = [], []
            for i, ti in enumerate(fused.t_ns):
                p, q = fused.position_xyz_m[i], fused.quat_wxyz[i]
                tfs = [_transform(FrameTransform, int(ti), WORLD, BODY, p, q)]
                tfs.append(_transform(FrameTransform, int(ti), BODY, CAMERA, *mount))
                tf_msgs.append((int(ti), FrameTransforms(transforms=tfs)))
                pose_msgs.append(
                    (int(ti), PoseInFrame(timestamp=_time(ti), frame_id=WORLD, pose=_pose(p, q)))
                )
            log_all(FrameTransformsChannel("/tf", context=ctx), "/tf", tf_msgs)
            log_all(PoseInFrameChannel("/furrow/pose", context=ctx), "/furrow/pose", pose_msgs)
            for name in PATH_NAMES:
                traj = fused if name == "fused" else out.path(name)
                if traj is None or len(traj.t_ns) == 0:
                    continue
                poses = [
                    _pose(traj.position_xyz_m[i], traj.quat_wxyz[i]) for i in range(len(traj.t_ns))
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
            patches = out.patches()
            names = out.class_names()
            if patches is not None and len(patches):
                log_all(
                    SceneUpdateChannel("/furrow/patches", context=ctx),
                    "/furrow/patches",
                    _patch_updates(patches, names),
                )
            ply = out.dir / "terrain_map.ply"
            if ply.is_file():
                log_all(
                    PointCloudChannel("/furrow/terrain", context=ctx),
                    "/furrow/terrain",
                    [(t0, _point_cloud(ply, t0))],
                )
            grid = _grid(out, origin, yaw, t0)
            if grid is not None:
                log_all(GridChannel("/furrow/map", context=ctx), "/furrow/map", [(t0, grid)])
            if images:
                log_all(CompressedImageChannel(IMAGE_TOPIC, context=ctx), IMAGE_TOPIC, images)
        finally:
            writer.close()
    layout = atomic_write_text(
        target.with_name(LAYOUT_FILE), json.dumps(foxglove_layout(list(counts)), indent=2) + "\n"
    )
    log.debug("%s: %s", target, ", ".join(f"{k} {v}" for k, v in counts.items()))
    return McapFiles(target, layout, counts)


def _transform(
    cls: Any, t_ns: int, parent: str, child: str, p: Sequence[float], q: Sequence[float]
) -> Any:
    from foxglove.messages import Quaternion, Vector3

    return cls(
        timestamp=_time(t_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        rotation=Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])),
    )
