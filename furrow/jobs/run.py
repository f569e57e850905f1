"""The main job, ``furrow run``: one log in, the output contract of DESIGN.md out.

read -> VO -> graph -> load model and features -> classify -> labels on poses -> map -> report.
Everything is written into a temporary folder that replaces ``out_dir`` only at the end, so a
failed or killed run leaves no half-written results and never damages an earlier one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.config import FurrowConfig, config_hash, dump_config

__all__ = ["STAGES", "PipelineResult", "run_pipeline"]

log = logging.getLogger(__name__)

STAGES = ("read", "vo", "graph", "features", "classify", "far range", "map", "report")
Progress = Callable[[str, int, int], None]
"""progress(stage, done, total): ``done == total`` marks the end of a stage."""


@dataclass
class PipelineResult:
    """What one ``furrow run`` produced: the output folder, its files and its figures."""

    out_dir: Path
    files: dict[str, Path]
    metrics: dict[str, Any]
    timing_s: dict[str, float] = field(default_factory=dict)

    def key_figures(self) -> dict[str, Any]:
        """The few numbers a batch summary shows per run."""
        return dict(self.metrics.get("key_figures", {}))


def run_pipeline(
    input_path: str | Path,
    out_dir: str | Path,
    config: FurrowConfig | None = None,
    model_dir: str | Path | None = None,
    progress: Progress | None = None,
) -> PipelineResult:
    """Run the main job on the log at ``input_path`` and write ``out_dir`` (DESIGN.md outputs).

    Works on what the log has: stereo or not (VO and the stitched ground map need it), GNSS or
    not, a terrain model or not (without one it still smooths, computes features and maps).

    Raises:
        ReaderError / DataError: the log cannot be read or is inconsistent.
        EstimationError: the trajectory cannot be estimated from the log.
        ClassifierError: the model does not match the features.
        WriterError: the output folder cannot be written.
    """
    from furrow.io import input_checksum, read_run
    from furrow.io.atomic import atomic_output_dir

    cfg = config or FurrowConfig()
    say = progress or (lambda stage, done, total: None)
    timing: dict[str, float] = {}
    clock = _Clock(timing, say)
    src = Path(input_path)

    cfg, preset_note = _input_preset(cfg, src)
    with clock("read"):
        run = read_run(src, cfg)
        model = _load_model(model_dir)
        if model is not None:  # the run's setting, not the one the model was trained with
            model.reject_below = cfg.classifier.reject_below
    with atomic_output_dir(out_dir) as tmp:
        with clock("vo"):
            vo = _visual_odometry(run, cfg, lambda d, n: say("vo", d, n))
        with clock("graph"):
            from furrow.graph import smooth_run

            smoothed = smooth_run(run, cfg, vo=vo)
        with clock("features"):
            feats, feature_notes = _features(run, smoothed, cfg, lambda d, n: say("features", d, n))
        with clock("classify"):
            patches = _with_true_slip(_classify(feats.table, model), run)
            states = _states_table(smoothed, patches)
        with clock("far range"):
            from furrow.jobs.map import run_far_range

            far = run_far_range(
                run, smoothed, patches, cfg, model_dir, lambda d, n: say("far range", d, n)
            )
        with clock("map"):
            files = _write_tables(tmp, cfg, smoothed, vo, patches, states, run)
            layers, map_files = _write_map(
                tmp, cfg, run, smoothed, states, patches, feats, model, far
            )
            files.update({p.name: p for p in map_files.paths})
            if far is not None:
                from furrow.jobs.map import SAMPLES_FILE

                files["far_range_samples"] = far.samples.save(tmp / SAMPLES_FILE)
        metrics = _metrics(run, smoothed, vo, patches, model, cfg, timing)
        metrics.update(_far_range_metrics(far, run, smoothed, vo, timing, cfg))
        metrics["config_hash"] = config_hash(cfg)
        metrics["input_checksum"] = input_checksum(src)
        metrics["input"] = str(src)
        graph_notes = [s["note"] for s in smoothed.noted_stats().values()]
        metrics["notes"] = [*preset_note, *graph_notes, *feature_notes, *map_files.notes]
        with clock("report"):
            files["report"] = tmp / "report.html"
            _write_report(tmp, run, smoothed, layers, patches, map_files, metrics, cfg, far)
        if cfg.map.mcap:
            with clock("mcap"):
                from furrow.io.results import Results
                from furrow.mapping.mcap import write_results_mcap

                mc = write_results_mcap(Results(tmp))  # metrics.json comes last, below
                files.update({"mcap": mc.mcap, "foxglove_layout": mc.layout})
        metrics["timing_s"] = timing
        from furrow.io.trajectory import write_json

        write_json(tmp / "metrics.json", metrics)
        files["metrics"] = tmp / "metrics.json"
    out = Path(out_dir)
    return PipelineResult(out, {k: out / Path(v).name for k, v in files.items()}, metrics, timing)


class _Clock:
    """Times each stage into ``timing`` and reports its start and end to ``say``."""

    def __init__(self, timing: dict[str, float], say: Progress) -> None:
        self.timing, self.say = timing, say

    def __call__(self, stage: str) -> _Clock:
        self.stage = stage
        return self

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()
        self.say(self.stage, 0, 1)

    def __exit__(self, *exc: object) -> None:
        self.timing[self.stage] = round(time.perf_counter() - self.t0, 3)
        if exc[0] is None:
            self.say(self.stage, 1, 1)


def _load_model(model_dir: str | Path | None):
    if model_dir is None:
        return None
    from furrow.classify.persist import load_model

    return load_model(model_dir)[0]


def _input_preset(cfg: FurrowConfig, src: Path) -> tuple[FurrowConfig, list[str]]:
    """``cfg`` with the settings the input's kind implies where the user set none (the KITTI
    rig: config.INPUT_PRESETS), and the note saying so (empty when nothing was applied)."""
    from furrow.config import with_input_preset
    from furrow.errors import ReaderError
    from furrow.io import detect_reader

    try:
        kind = detect_reader(src).name
    except ReaderError:
        return cfg, []  # read_run raises the reader's own error
    cfg, note = with_input_preset(cfg, kind)
    return cfg, [note] if note else []


def _visual_odometry(run, cfg: FurrowConfig, on_pair):
    from furrow.estimation.vo import vo_of_run

    return vo_of_run(run, cfg)


def _features(run, smoothed, cfg: FurrowConfig, on_frame):
    """The run's FeatureTable on the smoothed path, from what the log has.

    Without wheel encoders the controller's odometry stands in for the wheel rates (no motor
    currents: no f_r); without an IMU (or any wheel rates) the patches are cut on the path and
    carry the graph's slip only; without any wheel data (stereo only: the graph is VO alone)
    they carry no slip, and the stitched stereo ground points give them colour and geometry.
    Each fallback adds a note for metrics.json and the report."""
    import dataclasses

    from furrow.errors import DataError
    from furrow.features.extract import run_features

    notes: list[str] = []
    frun = run
    if run.wheels is None and run.wheel_odom is not None:
        frun = dataclasses.replace(run, wheels=_wheels_from_odometry(run.wheel_odom, cfg))
        notes.append(
            "no wheel encoders: the patch features take the wheel rates from the controller's "
            "odometry; without motor currents there is no motion resistance (f_r)"
        )
    if frun.imu is not None and frun.wheels is not None:
        return run_features(frun, smoothed, cfg, on_frame=on_frame), notes
    from furrow.features.extract import RunFeatures, with_stereo_features
    from furrow.features.patches import GroundPointCloud

    has_slip = frun.wheels is not None
    try:  # no IMU (or no wheel rates at all): the path's patches with the graph's slip
        table = _path_patches(run, smoothed, cfg, slip=has_slip)
    except DataError as err:
        raise DataError(f"{err}; no patch can be cut on this run") from None
    if not has_slip:
        notes.extend(_stereo_only_notes(run))
        return with_stereo_features(run, smoothed, table, cfg, on_frame=on_frame), notes
    notes.append(
        f"no proprioceptive features: the run has {', '.join(run.streams())}, and they need "
        "IMU and wheel data; patches.csv holds the path's patches with the graph's slip only"
    )
    return RunFeatures(table, GroundPointCloud.empty(), np.zeros(0, np.int64)), notes


def _stereo_only_notes(run) -> list[str]:
    """One note per output a run without wheel data (and without an IMU) cannot give."""
    notes = [
        "no wheel encoders or wheel odometry: the trajectory is smoothed from stereo VO alone "
        "with a constant-velocity prior; without wheel travel there is no slip or travel "
        "reduction (left out of states.csv's values, patches.csv and the key figures), and no "
        "wheel-only trajectory (wheel_tum.txt)",
        "no motor currents: no motion resistance (f_r)",
    ]
    if run.imu is None:
        notes.append(
            "no IMU: no vertical-acceleration features (a_z), and roll and pitch are relative "
            "to the first camera pose (taken as level), not to gravity"
        )
    else:
        notes.append("the IMU is not used without wheel data (no proprioceptive features)")
    if run.gnss is not None:
        notes.append("GNSS is not used without wheel data: the map is in local metres")
    return notes


def _wheels_from_odometry(odom, cfg: FurrowConfig):
    """Side wheel rates (rad/s, left and right) from the controller's forward speed and yaw
    rate: omega = (v -+ yaw_rate B / 2) / r with the configured track B and radius r."""
    from furrow.streams import WheelData

    veh = cfg.vehicle
    half = odom.yaw_rate_rad_s * veh.track_m / 2
    left = (odom.v_forward_m_s - half) / veh.wheel_radius_m
    right = (odom.v_forward_m_s + half) / veh.wheel_radius_m
    return WheelData(t_ns=odom.t_ns, omega_rad_s=np.column_stack([left, right]))


def _path_patches(run, smoothed, cfg: FurrowConfig, slip: bool = True) -> pd.DataFrame:
    """Patches every ``patches.travel_m`` of the smoothed path with the slip's patch mean,
    std and marginal sigma (unless ``slip`` is False: a graph without wheel travel has
    none), the footprints, and the ground-truth label when there is one."""
    from furrow.errors import DataError
    from furrow.features.patches import patch_footprints
    from furrow.features.proprio import (
        grouped_stats,
        patch_boundaries_ns,
        patch_index,
        patch_labels,
    )
    from furrow.features.table import finalize_table

    t = smoothed.t_ns
    step = np.linalg.norm(np.diff(smoothed.position_xyz_m, axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(step)])
    if dist[-1] < cfg.patches.travel_m:
        raise DataError(f"run {run.name!r}: travels {dist[-1]:.2f} m, less than one patch")
    bounds = patch_boundaries_ns(t, dist, cfg.patches.travel_m)
    n_p = len(bounds) - 1
    slip_cols: dict[str, Any] = {}
    if slip:
        # keyframe slip on a fine, even clock so that the patch means are time-weighted
        tt = np.arange(int(t[0]), int(t[-1]), 10_000_000, dtype=np.int64)
        g = patch_index(tt, bounds)
        tf, ttf = (t - t[0]).astype(float), (tt - t[0]).astype(float)
        st = grouped_stats(np.interp(ttf, tf, smoothed.slip), g, n_p)
        sig = grouped_stats(np.interp(ttf, tf, smoothed.slip_std), g, n_p)["mean"]
        from furrow.features.proprio import VehicleStates, travel_reduction_columns

        slip_cols = {"slip_mean": st["mean"], "slip_std": st["std"], "slip_sigma_mean": sig}
        slip_cols.update(
            travel_reduction_columns(
                tt,
                VehicleStates.from_smoothed(smoothed),
                g,
                n_p,
                {"slip_mean": st["mean"], "slip_sigma_mean": sig},
            )
        )
    table = pd.DataFrame(
        {
            "patch_id": np.arange(n_p),
            "run": run.name,
            "t_start_ns": bounds[:-1],
            "t_end_ns": bounds[1:],
            "distance_start_m": np.arange(n_p) * cfg.patches.travel_m,
            "distance_end_m": np.arange(1, n_p + 1) * cfg.patches.travel_m,
            **slip_cols,
            "valid_proprio": False,
            "valid_colour": False,
            "valid_geometric": False,
            "label": patch_labels(run, bounds),
        }
    )
    T_at = lambda tq: smoothed.interpolate(tq)["T_world_body"]  # noqa: E731
    return finalize_table(patch_footprints(table, t, smoothed.T_world_body, cfg, T_at))


def _classify(table: pd.DataFrame, model) -> pd.DataFrame:
    if model is None:
        return table
    return table.join(model.predict(table))


def _with_true_slip(patches: pd.DataFrame, run) -> pd.DataFrame:
    """Add ``slip_true``, the time mean of the ground truth's slip over each patch's time span
    (the same weighting as ``slip_mean``), when the run has a true slip."""
    gt = run.ground_truth
    if gt is None or gt.slip is None or not len(patches) or "t_start_ns" not in patches:
        return patches
    from furrow.features.proprio import grouped_stats, patch_index

    out = patches.copy()
    if "patch_kind" in patches and (patches["patch_kind"] == "time").any():
        # time windows may overlap and leave gaps: a mean per row's own span
        a = np.searchsorted(gt.t_ns, patches["t_start_ns"].to_numpy(np.int64), side="left")
        b = np.searchsorted(gt.t_ns, patches["t_end_ns"].to_numpy(np.int64), side="left")
        cs = np.concatenate([[0.0], np.cumsum(gt.slip)])
        with np.errstate(invalid="ignore", divide="ignore"):
            out["slip_true"] = np.where(b > a, (cs[b] - cs[a]) / (b - a), np.nan)
        return out
    bounds = np.append(patches["t_start_ns"].to_numpy(np.int64), patches["t_end_ns"].iloc[-1])
    g = patch_index(gt.t_ns, bounds)
    out["slip_true"] = grouped_stats(gt.slip, g, len(patches))["mean"]
    return out


def _states_table(smoothed, patches: pd.DataFrame) -> pd.DataFrame:
    """states.csv: the smoothed states per keyframe plus the layers of the patch under it."""
    from furrow.classify.poses import labels_at_poses

    states = pd.DataFrame(smoothed.states_table())
    column = "predicted_label" if "predicted_label" in patches.columns else "label"
    on = labels_at_poses(smoothed.t_ns, patches, method="time", label_column=column)
    pid = on["patch_id"].to_numpy()
    states["patch_id"] = pid
    for name in ("fr", "fr_uncomp", "az_rms_m_s2", "az_std_m_s2"):
        if name in patches.columns:
            vals = patches[name].to_numpy(dtype=float)
            states[name] = np.where(pid >= 0, vals[np.clip(pid, 0, None)], np.nan)
    if column == "predicted_label":
        states["predicted_label"] = on["label"].to_numpy(dtype=object)
    if "label" in patches.columns:
        truth = patches["label"].to_numpy(dtype=object)
        states["label"] = np.where(pid >= 0, truth[np.clip(pid, 0, None)], None)
    for c in on.columns:
        if c.startswith("score_"):
            states[c] = on[c].to_numpy()
    return states


def _write_tables(tmp: Path, cfg, smoothed, vo, patches, states, run) -> dict[str, Path]:
    from furrow.io.atomic import atomic_write_text

    files = {"config": atomic_write_text(tmp / "config.yaml", dump_config(cfg))}
    files.update(smoothed.write(tmp))
    states.to_csv(tmp / "states.csv", index=False)
    files["states"] = tmp / "states.csv"
    patches.to_csv(tmp / "patches.csv", index=False)
    files["patches"] = tmp / "patches.csv"
    if vo is not None:
        from furrow.jobs.vo import quality_csv

        files["vo_quality"] = atomic_write_text(tmp / "vo_quality.csv", quality_csv(vo))
    from furrow.graph.api import reference_at_keyframes

    ref, inside = reference_at_keyframes(smoothed, run)
    if ref is not None and inside.any():  # the truth at the keyframes, as the ATEs use it
        from furrow.io.trajectory import write_tum

        files["reference"] = tmp / "reference_tum.txt"
        write_tum(files["reference"], ref)
    return files


def _map_layers(smoothed, states: pd.DataFrame, model):
    from furrow.mapping import MapLayers

    label = states["predicted_label"].to_numpy(dtype=object) if model is not None else None
    if label is not None:
        label = np.array(["" if v is None or v != v else str(v) for v in label], dtype=object)
    classes = tuple(model.classes_) if model is not None else None
    scores = None
    if classes:
        scores = states[[f"score_{c}" for c in classes]].to_numpy(dtype=float)
    truth = states["label"].to_numpy(dtype=object) if "label" in states else None
    if truth is not None:
        truth = np.array(["" if v is None or v != v else str(v) for v in truth], dtype=object)
    return MapLayers(
        t_ns=smoothed.t_ns,
        position_xyz_m=smoothed.position_xyz_m,
        label=label,
        class_names=classes,
        scores=scores,
        slip=smoothed.slip,
        slip_std=smoothed.slip_std,
        f_r=states["fr"].to_numpy(float) if "fr" in states else None,
        az_rms_m_s2=states["az_rms_m_s2"].to_numpy(float) if "az_rms_m_s2" in states else None,
        label_truth=truth,
    )


def _write_map(tmp, cfg, run, smoothed, states, patches, feats, model, far=None):
    from furrow.mapping import ground_points_from_layers, write_terrain_map

    layers = _map_layers(smoothed, states, model)
    points = None
    if len(feats.points):
        points = ground_points_from_layers(
            feats.points.xyz_m,
            layers,
            rgb=feats.points.rgb,
            max_distance_m=cfg.map.point_layer_radius_m,
        )
    files = write_terrain_map(
        tmp,
        layers,
        patches=patches,
        points=points,
        config=cfg.map,
        run_origin_lla=run.gnss.origin_lla if run.gnss is not None else None,
        patch_size_m=(cfg.patches.length_m, cfg.patches.width_m),
        far_range=far.map if far is not None else None,
    )
    if far is not None:
        files.notes.extend(far.notes)
    return layers, files


def _far_range_metrics(far, run, smoothed, vo, timing, cfg) -> dict[str, Any]:
    """``far_range`` for metrics.json (see :func:`furrow.jobs.map.far_range_metrics`), or a note
    on why the run has no far-range map."""
    if far is None:
        if not cfg.map.far_range:
            return {}
        why = "no stereo images" if run.stereo is None else "no labelled tile and no model"
        return {"far_range": {"written": False, "reason": why}}
    from furrow.jobs.map import far_range_metrics

    n_vo = len(vo) if vo is not None else None
    out = far_range_metrics(far, run, smoothed, timing.get("vo"), n_vo)
    return {"far_range": {"written": True, **out}}


def _metrics(run, smoothed, vo, patches, model, cfg, timing) -> dict[str, Any]:
    """Every figure the run computed, and against the ground truth where there is one."""
    from furrow import __version__
    from furrow.graph.api import evaluate_against_truth

    dist = float(np.linalg.norm(np.diff(smoothed.position_xyz_m, axis=0), axis=1).sum())
    t_first, t_last = run.time_span_ns()
    key: dict[str, Any] = {
        "keyframes": len(smoothed),
        "duration_s": round((t_last - t_first) * 1e-9, 3),
        "distance_m": round(dist, 3),
        "travel_reduction": smoothed.travel_reduction,
        "travel_reduction_std": smoothed.travel_reduction_std,
        "travel_reduction_std_stat": smoothed.travel_reduction_std_stat,
        "travel_reduction_std_sys": smoothed.travel_reduction_std_sys,
        "calibrated": bool(cfg.calibration.calibrated),
        "patches": len(patches),
    }
    if not np.isfinite(smoothed.travel_reduction):  # VO-only graph: no wheel travel, no slip
        for name in [k for k in key if k.startswith("travel_reduction")]:
            del key[name]
    m: dict[str, Any] = {
        "furrow_version": __version__,
        "run": run.name,
        "calibrated": bool(cfg.calibration.calibrated),
        "calibration_sha256": cfg.calibration.sha256 if cfg.calibration.calibrated else None,
        "key_figures": key,
        "sensors": _sensors(run),
        "units": UNITS,
    }
    m["latent_constants"] = {
        k: smoothed.stats.get(k)
        for k in ("rolling_radius_scale", "rolling_radius_scale_std", "vo_scale", "vo_scale_std")
        if smoothed.stats.get(k) is not None
    }
    if vo is not None:
        if vo.disparity_offset_estimated:
            offset_how = "estimated on this run"
        elif cfg.calibration.vo_settings(cfg.vo, vo.image_width_px) is not cfg.vo:
            offset_how = "held at the calibration's (furrow calibrate)"
        else:
            offset_how = "held at vo.disparity_offset_px"
        m["vo"] = {
            "keyframes": len(vo),
            "failed_pairs": vo.n_failed,
            "pairs": len(vo.quality),
            "disparity_offset_px": float(vo.disparity_offset_px),
            "disparity_offset": offset_how,
        }
    m.update(smoothed.noted_stats())  # the receiver class, the orientation's sigma
    truth = evaluate_against_truth(smoothed, run)
    from furrow.graph.api import nees_blocks

    truth.update(nees_blocks(smoothed, run))
    m["truth"] = truth
    key.update({k: v for k, v in truth.items() if k.startswith("ate_") or k == "slip_rmse"})
    by = "label"
    if "label" in patches.columns and patches["label"].notna().any():
        per = patches[patches["label"].notna()].groupby("label")
        m["slip_by_true_terrain"] = {}
        for k, g in per:
            row = {"mean": float(g["slip_mean"].mean()), "std": float(g["slip_mean"].std(ddof=0))}
            if "slip_true" in g:
                row["true_mean"] = float(g["slip_true"].mean())
            m["slip_by_true_terrain"][str(k)] = {**row, "patches": int(len(g))}
    if model is not None:
        by = "predicted_label"
        cv = getattr(model, "cv_accuracy_", None)
        if cv:  # the model's own cross-validated accuracy, grouped by run first
            m["model_cv_accuracy"] = dict(cv)
        from furrow.metrics.classifier import UNKNOWN

        known = patches["predicted_label"].notna()
        m["label_counts"] = {
            str(k): int(v) for k, v in patches.loc[known, "predicted_label"].value_counts().items()
        }
        if "label" in patches.columns and patches["label"].notna().any():
            # accuracy over the accepted patches; the rejected ("unknown") ones counted apart
            rejected = known & patches["predicted_label"].eq(UNKNOWN) & patches["label"].notna()
            both = known & ~rejected & patches["label"].notna()
            acc = float((patches.loc[both, "predicted_label"] == patches.loc[both, "label"]).mean())
            m["classification"] = {"accuracy": acc, "patches": int(both.sum())}
            if rejected.any():
                n_all = int(both.sum() + rejected.sum())
                m["classification"]["rejected"] = int(rejected.sum())
                m["classification"]["coverage"] = float(both.sum() / n_all)
            key["accuracy"] = round(acc, 4)
    if by in patches.columns and patches[by].notna().any():
        g = patches[patches[by].notna()].groupby(by)["slip_mean"]
        m["slip_by_terrain"] = {str(k): float(v) for k, v in g.mean().items()}
    return m


UNITS = {
    "travel_reduction": "fraction (0.05 = 5 %), with its 1-sigma _std, _std_stat, _std_sys",
    "slip": "fraction, every slip figure (slip_rmse, slip_by_terrain, ...)",
    "slip_within_2sigma": "fraction of keyframes (0.95 expected)",
    "nees_<block>_mean": "dimensionless (nees_<block>_dof expected): position, position_h "
    "(horizontal), roll_pitch",
    "accuracy": "fraction of patches",
    "fr": "dimensionless (motion resistance coefficient)",
    "_m / _s / _deg / _rad / _m_s2": "metres, seconds, degrees, radians, m/s^2",
}
"""The units of the metrics.json keys whose name does not carry one (all SI)."""


def _sensors(run) -> dict[str, list[str]]:
    """The sensors a run has and lacks, by the names a user knows them by."""
    wheels = run.wheels
    have = {
        "stereo camera": run.stereo is not None,
        "wheel encoders": wheels is not None,
        "motor currents": wheels is not None and wheels.current_a is not None,
        "IMU": run.imu is not None,
        "GNSS": run.gnss is not None,
        "ground truth": run.ground_truth is not None,
    }
    if run.wheel_odom is not None:
        have["controller odometry"] = True
    return {
        "used": [k for k, v in have.items() if v],
        "missing": [k for k, v in have.items() if not v],
    }


def _write_report(tmp, run, smoothed, layers, patches, map_files, metrics, cfg, far=None) -> Path:
    from furrow.mapping import overview_rows, plots, write_report

    tracks = {"fused": (smoothed.t_ns, smoothed.position_xyz_m)}
    if smoothed.wheel_only is not None:
        tracks["wheel"] = (smoothed.t_ns, smoothed.wheel_only[:, :3, 3])
    if smoothed.vo_only is not None:
        tracks["VO"] = (smoothed.t_ns, smoothed.vo_only[:, :3, 3])
    gt = run.ground_truth
    ref = (gt.t_ns, gt.position_xyz_m) if gt is not None and gt.position_xyz_m is not None else None
    left_out: list[str] = []
    figures = plots.report_figures(
        layers,
        points=map_files.ply.points if map_files.ply is not None else None,
        patches=patches,
        trajectories=tracks,
        reference=ref,
        vehicle=cfg.vehicle,
        align="se3",  # as the ATE figures of metrics.json
        left_out=left_out,
        far_range=far.map if far is not None else None,
    )
    return write_report(
        tmp / "report.html",
        title=f"furrow run: {run.name}",
        subtitle=str(run.source or ""),
        overview=overview_rows(metrics),
        summary={k: v for k, v in metrics.items() if k != "notes"},
        figures=figures,
        left_out=left_out,
        tables=_report_tables(patches, metrics),
        notes=metrics.get("notes", []),
    )


def _report_tables(patches: pd.DataFrame, metrics: dict[str, Any]) -> dict[str, pd.DataFrame]:
    """The report's tables, with their rows named and their units in the headers."""
    shown = {
        "patch_id": ("patch", 1.0),
        "label": ("true terrain", None),
        "predicted_label": ("predicted terrain", None),
        "slip_mean": ("mean slip (%)", 100.0),
        "travel_reduction": ("travel reduction (%)", 100.0),
        "travel_reduction_std": ("travel reduction 1σ (%)", 100.0),
        "slip_eq22": ("slip, Eq. 22 (%)", 100.0),
        "fr": ("f_r (–)", 1.0),
        "fr_net": ("net f_r (–)", 1.0),
        "az_rms_m_s2": ("RMS a_z (m/s²)", 1.0),
        "az_std_m_s2": ("std a_z (m/s²)", 1.0),
        "n_points": ("ground points", 1.0),
    }
    table = pd.DataFrame(index=patches.index)
    for col, (name, scale) in shown.items():
        if col in patches.columns:
            v = patches[col]
            table[name] = v if scale in (None, 1.0) else v.astype(float) * scale
    tables = {"Patches (one row per patch of travel)": table}
    by = metrics.get("slip_by_true_terrain")
    if by:
        rows = []
        for terrain, r in by.items():
            row = {"terrain (ground truth)": terrain, "patches": r.get("patches")}
            row["estimated slip, mean (%)"] = 100.0 * r["mean"]
            row["std over patches (%)"] = 100.0 * r["std"]
            if "true_mean" in r:
                row["true slip, mean (%)"] = 100.0 * r["true_mean"]
            rows.append(row)
        tables["Slip by terrain (ground truth), one row per terrain class"] = pd.DataFrame(rows)
    return tables
