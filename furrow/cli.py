"""furrow's command line: each command parses its arguments and calls one library function.

Heavy imports happen inside the commands so that ``furrow --help`` is instant. The one error
handler in :func:`main` turns a FurrowError into a one-line message and exit code 1
(``--debug`` shows the traceback).
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import typer

from furrow.errors import FurrowError

app = typer.Typer(
    name="furrow",
    help="Offline state estimation and terrain mapping for agricultural ground vehicles.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
config_app = typer.Typer(help="Show or check furrow's configuration.", no_args_is_help=True)
eval_app = typer.Typer(help="Evaluate trajectories and classifiers.", no_args_is_help=True)
export_app = typer.Typer(help="Export an existing `furrow run` output.", no_args_is_help=True)
app.add_typer(config_app, name="config")
app.add_typer(eval_app, name="eval")
app.add_typer(export_app, name="export")

_state = {"debug": False}
CONFIG_OPTION = typer.Option(
    None, "--config", "-c", help="YAML config over the defaults; repeat to merge overlays in order."
)


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
    verbose: int = typer.Option(0, "--verbose", "-v", count=True, help="More log output."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Only warnings and errors."),
) -> None:
    _state["debug"] = debug
    _state["verbose"] = verbose
    level = logging.WARNING if quiet else (logging.DEBUG if verbose else logging.INFO)
    if sys.stderr.isatty():
        from rich.logging import RichHandler

        handler: logging.Handler = RichHandler(show_path=False, show_time=False, markup=False)
        fmt = "%(message)s"
    else:  # piped or captured: one plain line per record (rich would wrap long ones)
        handler = _StderrHandler()
        fmt = "%(levelname)s %(message)s"
    logging.basicConfig(level=level, format=fmt, handlers=[handler], force=True)
    if verbose < 2:
        for noisy in ("matplotlib", "PIL", "distributed", "asyncio", "numba", "numexpr"):
            logging.getLogger(noisy).setLevel(logging.WARNING)


class _StderrHandler(logging.StreamHandler):
    """A StreamHandler on whatever ``sys.stderr`` is when a record is written (as rich's
    handler does), not on the stream of the moment it was made."""

    @property  # type: ignore[override]
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


@config_app.command("dump")
def config_dump(config: list[Path] | None = CONFIG_OPTION) -> None:
    """Print the resolved configuration (defaults, or FILE over the defaults) as YAML."""
    from furrow.config import dump_config, load_config

    typer.echo(dump_config(load_config(config)), nl=False)


@app.command("inspect")
def inspect_cmd(
    run: Path = typer.Argument(..., help="A bag (.bag, .mcap, ROS2 folder), KITTI or CSV folder."),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """List the streams of RUN: counts, duration, rates, gaps, and what furrow uses them for."""
    from rich.console import Console

    from furrow.config import load_config
    from furrow.jobs.inspect import inspect_input, render_table

    report = inspect_input(run, load_config(config))
    Console().print(render_table(report))
    if report.error is not None:
        raise report.error


@app.command("demo")
def demo_cmd(
    out: Path | None = typer.Option(
        None, "--out", help="Demo folder (default: a new temporary one); reused sims are kept."
    ),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """Simulate the training runs (four terrains, each out and back under two lights) and a
    mixed test route, train a colour+proprio_ext model, run the pipeline on the test route and
    print slip per terrain, accuracy and ATE."""
    from furrow.config import load_config
    from furrow.jobs.demo import run_demo

    _quiet_dask()
    result = run_demo(out, load_config(config), on_stage=lambda msg: typer.echo(msg, err=True))
    typer.echo(result.summary())


@app.command("simulate")
def simulate_cmd(
    route: str = typer.Argument(
        ...,
        help="Route YAML or preset: train-ploughed, train-unploughed, train-dirt-road, "
        "train-gravel, mixed, olive-grove, high-slip, reference (concrete, for calibration), "
        "parcels (2-D fields, a yard and a headland beside and under the path).",
    ),
    out: Path = typer.Option(..., "--out", help="Output folder (replaced if it exists)."),
    seed: int = typer.Option(0, "--seed", help="Random seed: same seed, same run."),
    duration: float | None = typer.Option(None, "--duration", help="Stop after S seconds."),
    resolution: str = typer.Option("640x480", "--resolution", help="Image size WxH."),
    no_images: bool = typer.Option(False, "--no-images", help="Leave the stereo images out."),
    image_format: str = typer.Option("png", "--image-format", help="png or jpeg."),
    catalogue: Path | None = typer.Option(
        None, "--catalogue", help="Terrain catalogue YAML (default: the route's or furrow's)."
    ),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """Simulate a field run: DIR/run.mcap, ground_truth.csv, sim_truth.json, label_map.npz,
    route.yaml."""
    from furrow.config import load_config
    from furrow.jobs.simulate import parse_resolution, simulate

    result = simulate(
        route,
        seed,
        out,
        duration_s=duration,
        resolution=parse_resolution(resolution),
        images=not no_images,
        image_format=image_format,
        config=load_config(config),
        catalogue=catalogue,
    )
    typer.echo(result.summary())


@app.command("vo")
def vo_cmd(
    run: Path = typer.Argument(..., help="A run with stereo images (bag or KITTI folder)."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    config: list[Path] | None = CONFIG_OPTION,
    frame: str = typer.Option(
        "auto", "--frame", help="Poses of: camera, body, or auto (camera for KITTI)."
    ),
) -> None:
    """Stereo visual odometry: writes vo_tum.txt, vo_quality.csv and vo_motions.csv."""
    from furrow.config import load_config
    from furrow.jobs.vo import vo_from_run

    res = vo_from_run(run, out, load_config(config), frame=frame)
    r = res.result
    typer.echo(
        f"{len(r.quality)} stereo pairs, {len(r)} keyframes, {r.n_failed} failed; "
        f"{res.frame} poses in {res.tum}"
    )


@app.command("smooth")
def smooth_cmd(
    run: Path = typer.Argument(..., help="A run: bag, KITTI folder or proprio CSV folder."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """Factor-graph smoothing with latent wheel slip, from VO, GNSS or both as the log allows:
    writes trajectory_tum.txt, states.csv, wheel_tum.txt, vo_tum.txt, smooth_metrics.json."""
    from furrow.config import load_config
    from furrow.jobs.smooth import smooth_to_folder

    rep = smooth_to_folder(run, out, load_config(config))
    m = rep.metrics
    tr = travel_reduction_text(m) if "travel_reduction" in m else "no wheel data: no slip"
    typer.echo(
        f"{m['keyframes']} keyframes ({m['stats'].get('vo_factors', 0)} VO, "
        f"{m['stats'].get('gnss_factors', 0)} GNSS factors), {tr}; "
        f"wrote {rep.out_dir}"
    )


def travel_reduction_text(k: dict) -> str:
    """'travel reduction 0.41 % +- 2.02 % (uncalibrated: 0.05 % statistical, 2.02 %
    systematic)' from metrics with the travel_reduction keys."""
    tr, sd = k.get("travel_reduction"), k.get("travel_reduction_std")
    text = f"travel reduction {100 * tr:.2f} %" + (f" +- {100 * sd:.2f} %" if sd else "")
    stat, sd_sys = k.get("travel_reduction_std_stat"), k.get("travel_reduction_std_sys")
    if stat is not None and sd_sys is not None:
        how = "calibrated" if k.get("calibrated") else "uncalibrated"
        text += f" ({how}: {100 * stat:.2f} % statistical, {100 * sd_sys:.2f} % systematic)"
    return text


@app.command("calibrate")
def calibrate_cmd(
    runs: list[Path] = typer.Argument(..., help="Reference runs on hard ground (bag or folder)."),
    out: Path = typer.Option(
        ..., "--out", help="The calibration overlay to write (YAML); calibration.html beside it."
    ),
    config: list[Path] | None = CONFIG_OPTION,
    distance_m: float | None = typer.Option(
        None, "--distance-m", help="Surveyed length of the straight line every straight leg drives."
    ),
    distance_sigma_m: float = typer.Option(0.01, "--distance-sigma-m", help="Its uncertainty (m)."),
    surface: str | None = typer.Option(
        None, "--surface", help="The ground, when the runs carry no label (e.g. concrete)."
    ),
) -> None:
    """Zero-condition rolling radius per side, VO scale, effective track and drivetrain loss
    from reference runs: a config overlay to load with -c (travel reduction, ASABE S296)."""
    from furrow.config import load_config
    from furrow.jobs.calibrate import calibrate, write_calibration

    res = calibrate(
        runs,
        load_config(config),
        distance_m=distance_m,
        distance_sigma_m=distance_sigma_m,
        surface=surface,
        progress=lambda msg: typer.echo(msg, err=True),
    )
    files = write_calibration(res, out)
    c = res.calibration
    sd = [float(c.covariance[i][i]) ** 0.5 for i in range(3)]
    r = c.wheel_radius_m
    lam = "n/a" if c.vo_scale is None else f"{100 * c.vo_scale:+.3f} % +- {100 * sd[2]:.3f} %"
    typer.echo(
        f"r0 left {c.rolling_radius_left_m:.5f} m +- {r * sd[0]:.5f}, right "
        f"{c.rolling_radius_right_m:.5f} m +- {r * sd[1]:.5f} ({c.reference}); VO scale {lam}; "
        f"{len(res.legs)} straight legs; wrote {files['calibration']} and {files['html']}"
    )
    for note in res.notes:
        typer.echo(f"note: {note}", err=True)


@eval_app.command("trajectory")
def eval_trajectory(
    est: Path = typer.Argument(
        ..., help="Estimated trajectory: TUM (t x y z qx qy qz qw) or KITTI."
    ),
    ref: Path = typer.Option(..., "--ref", help="Reference trajectory: TUM or KITTI."),
    align: str = typer.Option("se3", "--align", help="Alignment: se3, sim3, origin or none."),
    segments: str | None = typer.Option(
        None, "--segments", help="KITTI drift segment lengths in m, e.g. 10,20,30 (default: fit)."
    ),
    rpe_delta: float = typer.Option(1.0, "--rpe-delta", help="RPE pose-pair spacing."),
    rpe_unit: str = typer.Option("frames", "--rpe-unit", help="RPE spacing unit: frames or m."),
    max_diff: float = typer.Option(0.01, "--max-diff", help="Max time difference to match (s)."),
    kitti_rate: float = typer.Option(10.0, "--kitti-rate", help="Rate of KITTI files (Hz)."),
    out: Path | None = typer.Option(None, "--out", help="Write every figure to this JSON file."),
) -> None:
    """APE, RPE, KITTI-style drift and end-point error of EST against --ref."""
    from rich.console import Console
    from rich.table import Table

    from furrow.errors import ConfigError
    from furrow.eval.trajectory import ALIGNMENTS, evaluate_trajectory_files

    if align not in ALIGNMENTS:
        raise ConfigError(f"--align {align}: use one of {', '.join(ALIGNMENTS)}")
    lengths = None
    if segments:
        try:
            lengths = [float(x) for x in segments.split(",") if x.strip()]
        except ValueError:
            raise ConfigError(f"--segments {segments}: give metres like 10,20,30") from None
    result = evaluate_trajectory_files(
        est,
        ref,
        out_json=out,
        kitti_rate_hz=kitti_rate,
        align=align,
        max_diff_s=max_diff,
        segment_lengths_m=lengths,
        rpe_delta=rpe_delta,
        rpe_delta_unit=rpe_unit,
    )
    table = Table(title=f"{est.name} vs {ref.name}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in result.table_rows():
        table.add_row(name, value)
    Console().print(table)
    if out is not None:
        typer.echo(f"wrote {out}")


RUNS_ARGUMENT = typer.Argument(
    ..., help="Labelled runs: proprio CSV folders, bags, or folders of class image folders."
)
STRICT_OPTION = typer.Option(
    False, "--strict", help="Fail on the first run that cannot serve instead of skipping it."
)


@app.command("train")
def train_cmd(
    runs: list[Path] = RUNS_ARGUMENT,
    features: str | None = typer.Option(
        None, "--features", "-f", help="Feature sets, e.g. colour+proprio, proprio_ext, all."
    ),
    out: Path = typer.Option(..., "--out", help="Model folder (model.joblib + model.json)."),
    config: list[Path] | None = CONFIG_OPTION,
    strict: bool = STRICT_OPTION,
) -> None:
    """Train a terrain classifier on the labelled patches of RUNS and save it to --out
    (runs that cannot serve are skipped with a warning, unless --strict)."""
    from furrow.config import load_config
    from furrow.jobs.train import train_model

    result = train_model(runs, out, features, load_config(config), strict=strict)
    typer.echo(result.usage.summary_line())
    counts = ", ".join(f"{k} {v}" for k, v in sorted(result.class_counts.items()))
    typer.echo(
        f"trained {result.features} on {result.n_patches} patches of {result.n_runs} runs "
        f"({counts}); {len(result.submodels)} sub-model(s): {', '.join(result.submodels)}"
    )
    if result.cv_accuracy:
        typer.echo(f"cross-validated {result.headline()}")
    typer.echo(f"model: {result.model_dir}")


@app.command("classify")
def classify_cmd(
    run: list[Path] = typer.Argument(..., help="Run(s) to classify (same kinds as train)."),
    model: Path = typer.Option(..., "--model", help="Model folder written by `furrow train`."),
    out: Path = typer.Option(..., "--out", help="Output folder for patches.csv."),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """Label every patch of RUN with a trained model; write --out/patches.csv."""
    from furrow.config import load_config
    from furrow.jobs.train import classify_paths

    result = classify_paths(run, model, out, load_config(config))
    counts = ", ".join(f"{k} {v}" for k, v in sorted(result.label_counts.items()))
    extra = f", {result.n_unclassified} unclassified" if result.n_unclassified else ""
    typer.echo(f"{result.n_patches} patches: {counts}{extra}")
    typer.echo(f"wrote {result.patches_csv}")


@eval_app.command("classifier")
def eval_classifier_cmd(
    runs: list[Path] = RUNS_ARGUMENT,
    features: str | None = typer.Option(
        None, "--features", "-f", help="Feature sets, e.g. colour+proprio, proprio_ext, all."
    ),
    protocol: str = typer.Option(
        "kfold", "--protocol", help="kfold (stratified), grouped (by run) or holdout (--test)."
    ),
    test: list[Path] | None = typer.Option(None, "--test", help="Test runs for holdout."),
    out: Path | None = typer.Option(None, "--out", help="Write CSV, Markdown and PNG here."),
    config: list[Path] | None = CONFIG_OPTION,
    strict: bool = STRICT_OPTION,
) -> None:
    """Cross-validate (or hold out) a terrain classifier: the paper's per-class tables."""
    from furrow.config import load_config
    from furrow.errors import ConfigError
    from furrow.eval.classifier import PROTOCOLS, evaluate_paths

    if protocol not in PROTOCOLS:
        raise ConfigError(f"--protocol {protocol}: use one of {', '.join(PROTOCOLS)}")
    report = evaluate_paths(
        runs, features, protocol, load_config(config), test or None, out, strict=strict
    )
    typer.echo(report.to_text(), nl=False)
    if out is not None:
        typer.echo(f"wrote {out}")


@app.command("features")
def features_cmd(
    run: Path = typer.Argument(..., help="A run: bag, KITTI folder or proprio CSV folder."),
    out: Path = typer.Option(..., "--out", help="Output folder for patches.csv."),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """Terrain features per ground patch on the smoothed path: writes patches.csv."""
    from furrow.config import load_config
    from furrow.jobs.chain import features_to_folder

    rep = features_to_folder(run, out, load_config(config))
    t = rep.table
    flags = {m: int(t[f"valid_{m}"].sum()) for m in ("proprio", "colour", "geometric")}
    typer.echo(f"{len(t)} patches (valid: {flags}); wrote {rep.patches_csv}")


@app.command("run")
def run_cmd(
    run: Path = typer.Argument(..., help="A bag (.bag, .mcap, ROS2 folder) or dataset folder."),
    out: Path = typer.Option(..., "--out", help="Output folder (replaced only on success)."),
    model: Path | None = typer.Option(None, "--model", help="Terrain model from `furrow train`."),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """The main job: smoothed trajectory with slip, terrain features, labels, map and report."""
    from furrow.config import load_config
    from furrow.jobs.run import run_pipeline

    with _stage_progress() as progress:
        res = run_pipeline(run, out, load_config(config), model, progress=progress)
    k = res.key_figures()
    typer.echo(_key_line(k))
    typer.echo(f"report: {res.files['report']}")


@export_app.command("mcap")
def export_mcap_cmd(
    out_dir: Path = typer.Argument(..., help="A `furrow run` output folder."),
    with_source: bool = typer.Option(
        False, "--with-source", help="Copy the source log's left camera images in."
    ),
) -> None:
    """results.mcap (Foxglove schemas, the log's clock) and foxglove_layout.json in OUT_DIR."""
    from furrow.jobs.export import export_mcap

    files = export_mcap(out_dir, with_source=with_source)
    typer.echo(f"{files.mcap}: " + ", ".join(f"{t} {n}" for t, n in files.counts.items()))
    typer.echo(f"layout: {files.layout} (Foxglove: Layouts > Import from file)")


@app.command("map")
def map_cmd(
    out_dir: Path = typer.Argument(..., help="A `furrow run` output folder."),
    model: Path | None = typer.Option(
        None, "--model", help="Terrain model from `furrow train` (its far-range training tiles)."
    ),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """The far-range terrain map of an existing run output: map_*.tif layers, class regions."""
    from furrow.config import load_config
    from furrow.jobs.demo import far_range_line
    from furrow.jobs.map import map_output_dir

    cfg = load_config(config) if config else None
    fig = map_output_dir(out_dir, model, cfg)
    typer.echo(far_range_line(fig))
    typer.echo("layers: " + ", ".join(str(out_dir / n) for n in fig.get("rasters", [])))


@app.command("batch")
def batch_cmd(
    runs: list[Path] = typer.Argument(..., help="Inputs, one task each."),
    out: Path = typer.Option(..., "--out", help="Root folder: one sub-folder per run."),
    model: Path | None = typer.Option(None, "--model", help="Terrain model from `furrow train`."),
    workers: int = typer.Option(2, "--workers", "-j", help="Local worker processes."),
    scheduler: str | None = typer.Option(None, "--scheduler", help="Existing dask scheduler."),
    config: list[Path] | None = CONFIG_OPTION,
) -> None:
    """`furrow run` on many inputs on dask.distributed; resumable; exit 1 if any run failed."""
    from rich.progress import Progress

    from furrow.config import load_config
    from furrow.errors import FurrowError
    from furrow.jobs.batch import run_batch

    _quiet_dask()
    with Progress(transient=True) as bar:
        task = bar.add_task("runs", total=len(runs))

        def tick(item, done, total):
            bar.update(task, completed=done, description=f"{item.run}: {item.status}")

        res = run_batch(
            runs,
            out,
            config=load_config(config),
            model_dir=model,
            workers=workers,
            scheduler=scheduler,
            on_progress=tick,
        )
    for it in res.items:
        typer.echo(
            f"{it.run}: {it.status} ({it.duration_s:.1f} s){' ' + it.error if it.error else ''}"
        )
    typer.echo(f"summary: {res.summary_csv}")
    if res.n_failed:
        raise FurrowError(f"batch: {res.n_failed} of {len(res.items)} runs failed (see above)")


study_app = typer.Typer(help="Studies across many `furrow run` outputs.", no_args_is_help=True)
app.add_typer(study_app, name="study")


@study_app.command("slip")
def study_slip_cmd(
    out_dirs: list[Path] = typer.Argument(..., help="Output folders of `furrow run`."),
    by: str = typer.Option("auto", "--by", help="label (truth), predicted_label, or auto."),
    speed_bins: str | None = typer.Option(None, "--speed-bins", help="Edges in m/s: 0,0.4,0.8"),
    out: Path | None = typer.Option(None, "--out", help="Folder for slip_study.csv/.md/.png."),
    level: float = typer.Option(0.95, "--level", help="Confidence level of the intervals."),
    include_turning: bool = typer.Option(
        False, "--include-turning", help="Keep the patches flagged turning (default: left out)."
    ),
    strict: bool = STRICT_OPTION,
) -> None:
    """Travel reduction per terrain class with bootstrap CIs (runs resampled whole)."""
    from furrow.errors import ConfigError
    from furrow.eval.studies import write_slip_study

    if not 0 < level < 1:
        raise ConfigError(f"--level {level}: give a confidence level between 0 and 1, e.g. 0.95")
    bins = [float(x) for x in speed_bins.split(",")] if speed_bins else None
    res, files = write_slip_study(
        out_dirs,
        out,
        by=by,
        speed_bins_m_s=bins,
        level=level,
        include_turning=include_turning,
        strict=strict,
    )
    typer.echo(res.to_markdown())
    for f in files:
        typer.echo(f"wrote {f}")


@study_app.command("localisation")
def study_localisation_cmd(
    out_dirs: list[Path] = typer.Argument(..., help="Output folders of `furrow run`."),
    out: Path | None = typer.Option(None, "--out", help="Folder for the table and box plot."),
    strict: bool = STRICT_OPTION,
) -> None:
    """VO vs wheel vs fused across runs with a reference: APE, RPE, KITTI drift, NEES."""
    from furrow.eval.studies import write_localisation_study

    res, files = write_localisation_study(out_dirs, out, strict=strict)
    typer.echo(res.to_markdown())
    for f in files:
        typer.echo(f"wrote {f}")


def _quiet_dask() -> None:
    """Keep dask's INFO lines (cluster start and stop) out of the output unless -vv: importing
    distributed sets its loggers from dask's config, over what the root callback set."""
    import distributed  # noqa: F401

    if _state.get("verbose", 0) < 2:
        for name in ("distributed", "distributed.scheduler", "distributed.nanny"):
            logging.getLogger(name).setLevel(logging.WARNING)


def _key_line(k: dict) -> str:
    parts = [f"{k.get('keyframes', 0)} keyframes, {k.get('distance_m', 0):.1f} m"]
    if k.get("travel_reduction") is not None:
        parts.append(travel_reduction_text(k))
    for name in ("fused", "vo", "wheel"):
        if f"ate_{name}_m" in k:
            parts.append(f"ATE {name} {k[f'ate_{name}_m']:.3f} m")
    if "accuracy" in k:
        parts.append(f"patch accuracy {100 * k['accuracy']:.1f} %")
    return "; ".join(parts)


def _stage_progress():
    """A rich progress display with one bar per pipeline stage (silent when not a terminal)."""
    import contextlib
    import sys as _sys

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    if not _sys.stderr.isatty():
        return contextlib.nullcontext(None)

    @contextlib.contextmanager
    def ctx():
        with Progress(
            TextColumn("{task.description:>10}"), BarColumn(), TimeElapsedColumn(), transient=False
        ) as bar:
            tasks: dict[str, int] = {}

            def progress(stage: str, done: int, total: int) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=total)
                bar.update(tasks[stage], completed=done, total=total)

            yield progress

    return ctx()


def main() -> None:
    """Console entry point: run the app, mapping FurrowError to one line and exit code 1."""
    try:
        code = app(standalone_mode=False)
        if code == 130:  # typer turns KeyboardInterrupt into this return value
            raise KeyboardInterrupt
        if isinstance(code, int) and code:
            sys.exit(code)
    except FurrowError as err:
        if _state["debug"]:
            raise
        typer.echo(f"furrow: error: {err}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        typer.echo("furrow: interrupted", err=True)
        # the outputs are already cleaned up (unwinding ran the atomic writers' exits); leave
        # at once: a pending interrupt during the interpreter's shutdown (library threads,
        # atexit hooks) would otherwise turn the exit code into -SIGINT (seen once under load)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    except Exception as err:  # usage errors: typer bundles its own click (typer._click)
        from typer import Abort, Exit
        from typer._click import ClickException

        if isinstance(err, Exit):
            sys.exit(err.exit_code)
        if isinstance(err, ClickException):
            err.show()
            sys.exit(err.exit_code)
        if isinstance(err, Abort):
            sys.exit(1)
        raise


if __name__ == "__main__":
    main()
