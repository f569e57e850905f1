"""The bad-input suite: each case through the command line exits with code 1, prints exactly
one line on stderr naming the problem (no traceback), and leaves an earlier output folder as it
was.

Inputs are made in tmp_path: bags written with furrow's own bag writer and rosbags' Writer
(tests/test_rosbag_errors.py), CSV runs copied from ../shared/data/vulpi_husky or written
here. Most cases run ``furrow`` in this process through the console entry point; those that
need a process of their own (a file size limit, SIGINT, two writers at once, another user)
start one.
"""

from __future__ import annotations

import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_cli_errors import run_cli
from test_rosbag_errors import BAD_INPUTS, IMU, JOINTS, T0_NS, Msgs, imu_series, write_bag

from furrow.config import dump_config
from furrow.streams import GnssData, ImuData, Run, StereoCalibration, StereoSequence, WheelData

EARLIER = {"metrics.json": '{"earlier": true}\n', "patches.csv": "patch_id\n0\n"}
"""An earlier output folder's files: every case checks they are untouched."""

Case = Callable[[Path, Path], tuple[list[str], str]]
"""case(tmp, earlier_out) -> (furrow arguments, regex the one stderr line must match)."""


# --------------------------------------------------------------------------- inputs


def synthetic_run(seconds: float = 6.0, imu_hz: float = 100.0, stereo=None, gnss=False) -> Run:
    """IMU + four wheels with currents, driving at 0.5 m/s (and a small stereo camera)."""
    ti = T0_NS + np.arange(int(seconds * imu_hz)) * int(1e9 / imu_hz)
    tw = T0_NS + np.arange(int(seconds * 20)) * 50_000_000
    rng = np.random.default_rng(0)
    accel = np.column_stack(
        [0.05 * rng.standard_normal(ti.size)] * 2 + [9.8 + 0.1 * rng.standard_normal(ti.size)]
    )
    run = Run(
        name="synthetic",
        imu=ImuData(t_ns=ti, gyro_rad_s=0.01 * rng.standard_normal((ti.size, 3)), accel_m_s2=accel),
        wheels=WheelData(
            t_ns=tw, omega_rad_s=np.full((tw.size, 4), 3.0), current_a=np.full((tw.size, 4), 5.0)
        ),
        gnss=(
            GnssData(
                t_ns=tw[::4],
                position_enu_m=np.column_stack(
                    [0.5 * (tw[::4] - T0_NS) * 1e-9, np.zeros((tw[::4].size, 2))]
                ),
                cov_3x3=np.tile(np.eye(3) * 0.01, (tw[::4].size, 1, 1)),
                origin_lla=(45.0, 9.0, 100.0),
            )
            if gnss
            else None
        ),
        stereo=stereo,
    )
    return run


CALIB = StereoCalibration(fx=60.0, fy=60.0, cx=32.0, cy=24.0, baseline_m=0.12, width=64, height=48)


class _Frames:
    """A stand-in stereo sequence for the writer: ``sizes[i]`` is pair i's (W, H)."""

    def __init__(self, n: int, calibration, sizes=None) -> None:
        self.t_ns = T0_NS + np.arange(n) * 100_000_000
        self.calibration = calibration
        self.sizes = sizes or {}

    def __len__(self) -> int:
        return self.t_ns.size

    def __iter__(self):
        rng = np.random.default_rng(1)
        for i, t in enumerate(self.t_ns):
            w, h = self.sizes.get(i, (64, 48))
            img = rng.integers(0, 255, (h, w), dtype=np.uint8)
            yield int(t), img, img


def write_synthetic(path: Path, run: Run, stereo=None, fmt: str = "ros1") -> Path:
    from furrow.io.bagwriter import write_run

    if stereo is not None:
        ok = StereoSequence(stereo.t_ns, CALIB, lambda i: (None, None))
        run = Run(name=run.name, imu=run.imu, wheels=run.wheels, gnss=run.gnss, stereo=ok)
        object.__setattr__(run, "stereo", stereo)  # the writer only iterates it
    return write_run(run, path, fmt=fmt)  # type: ignore[arg-type]


def good_csv_run(tmp: Path, data_root: Path, cls: str = "CONCRETE", n: int = 2) -> Path:
    """A real Vulpi run copied into ``tmp/good`` (CONCRETE/2: 5 patches, a few seconds)."""
    d = tmp / "good"
    d.mkdir(exist_ok=True)
    for k in ("imu", "pro"):
        shutil.copyfile(data_root / "vulpi_husky" / cls / f"{k}_{n}.csv", d / f"{k}_{n}.csv")
    return d


def config_file(tmp: Path, text: str) -> Path:
    p = tmp / "furrow.yaml"
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- cases


def _from_bad_inputs(name: str) -> Case:
    """Today's bad bags (tests/test_rosbag_errors.py) through ``furrow run --out``."""

    def case(tmp: Path, out: Path) -> tuple[list[str], str]:
        path, cfg, _, pattern = BAD_INPUTS[name](tmp)
        args = ["run", str(path), "--out", str(out)]
        if cfg is not None:
            args += ["-c", str(config_file(tmp, dump_config(cfg)))]
        return args, pattern

    return case


def misspelt_key(tmp, out):
    cfg = config_file(tmp, "sensors:\n  topicz:\n    imu: /imu/data\n")
    return ["run", str(tmp), "--out", str(out), "-c", str(cfg)], r"unknown key 'sensors\.topicz'"


def yaml_syntax(tmp, out):
    cfg = config_file(tmp, "patches:\n  travel_m: [0.7\n")
    return ["run", str(tmp), "--out", str(out), "-c", str(cfg)], r"furrow\.yaml.*(YAML|yaml)"


def bad_value(tmp, out):
    cfg = config_file(tmp, "patches:\n  travel_m: -1\n")
    return ["run", str(tmp), "--out", str(out), "-c", str(cfg)], r"patches\.travel_m"


def unknown_preset(tmp, out):
    cfg = config_file(tmp, "vehicle: tractor_9000\n")
    return [
        "run",
        str(tmp),
        "--out",
        str(out),
        "-c",
        str(cfg),
    ], r"unknown vehicle preset 'tractor_9000'"


def truncated_mcap(tmp, out):
    bag = write_bag(tmp / "good.mcap", imu_series(Msgs(ros1=False), 50), ros1=False)
    cut = tmp / "cut.mcap"
    cut.write_bytes(bag.read_bytes()[: int(bag.stat().st_size * 0.7)])
    return ["run", str(cut), "--out", str(out)], r"cut\.mcap: cannot read the bag"


def ros2_without_metadata(tmp, out):
    from rosbags.rosbag2 import Writer

    m = Msgs(ros1=False)
    folder = tmp / "ros2bag"
    with Writer(folder, version=9) as w:
        conn = w.add_connection("/imu/data", IMU, typestore=m.ts)
        for _, _, t, msg in imu_series(m, 20):
            w.write(conn, t, m.serialize(msg, IMU))
    (folder / "metadata.yaml").unlink()
    return ["run", str(folder), "--out", str(out)], r"ros2bag.*metadata\.yaml"


def empty_bag_file(tmp, out):
    (tmp / "empty.bag").write_bytes(b"")
    return ["run", str(tmp / "empty.bag"), "--out", str(out)], r"empty\.bag: cannot read the bag"


def duplicate_stamps(tmp, out):
    m = Msgs()
    msgs = imu_series(m, 10)
    t = msgs[3][2]
    msgs.insert(4, ("/imu/data", IMU, t + 1000, m.imu(t, gyro=(0.1, 0.0, 0.0), seq=4)))
    bag = write_bag(tmp / "dup.bag", msgs)
    return [
        "run",
        str(bag),
        "--out",
        str(out),
    ], r"dup\.bag: topic /imu/data: imu: timestamps must increase; sample 4"


def clock_jump(tmp, out):
    m = Msgs()
    msgs = imu_series(m, 10)
    jump = 3 * 3600 * 10**9
    msgs = msgs[:5] + [
        (tp, ty, t + jump, m.imu(t + jump, seq=i + 5)) for i, (tp, ty, t, _) in enumerate(msgs[5:])
    ]
    bag = write_bag(tmp / "jump.bag", msgs)
    return [
        "run",
        str(bag),
        "--out",
        str(out),
    ], r"jump\.bag: topic /imu/data: imu: timestamps jump by 3\.00 h between samples 4 and 5"


def image_size_changes(tmp, out):
    bag = write_synthetic(tmp / "sizes.bag", synthetic_run(), _Frames(20, CALIB, {6: (80, 60)}))
    return [
        "run",
        str(bag),
        "--out",
        str(out),
    ], r"stereo: left image 6 is 80x60, the calibration \(and the stream\) 64x48"


def camera_fx_zero(tmp, out):
    bad = SimpleNamespace(
        **{k: getattr(CALIB, k) for k in ("fy", "cx", "cy", "baseline_m", "width", "height")}
    )
    bad.fx, bad.rectified = 0.0, True
    bad.K = np.array([[0.0, 0, 32], [0, 60, 24], [0, 0, 1]])
    bad.K_left = bad.K_right = bad.D_left = bad.D_right = None
    bag = write_synthetic(tmp / "fx0.bag", synthetic_run(), _Frames(5, bad))
    return (
        [
            "run",
            str(bag),
            "--out",
            str(out),
        ],
        r"left/camera_info: CameraInfo has fx = 0, fy = 60",
    )


def nan_encoder(tmp, out):
    m = Msgs()
    names = ["front_left_wheel", "rear_left_wheel", "front_right_wheel", "rear_right_wheel"]
    msgs = []
    for i in range(20):
        t = T0_NS + i * 50_000_000
        om = [3.0, 3.0, float("nan") if i == 7 else 3.0, 3.0]
        msgs.append(("/joint_states", JOINTS, t, m.joints(t, names, om, [5.0] * 4, seq=i)))
    bag = write_bag(tmp / "nan_wheels.bag", msgs)
    return (
        ["run", str(bag), "--out", str(out)],
        r"nan_wheels\.bag: topic /joint_states: wheels: omega_rad_s has a non-finite value .*"
        r" at sample 7",
    )


def imu_one_hz(tmp, out):
    bag = write_synthetic(tmp / "slow_imu.bag", synthetic_run(seconds=20.0, imu_hz=1.0))
    return [
        "run",
        str(bag),
        "--out",
        str(out),
    ], r"the IMU runs at 1\.0 Hz; terrain features need >= 10 Hz"


def gnss_no_fix(tmp, out):
    from rosbags.rosbag1 import Writer

    m = Msgs()
    T = m.T
    fixes = []
    for i in range(20):
        t = T0_NS + i * 100_000_000
        st = T["sensor_msgs/msg/NavSatStatus"](status=-1, service=1)
        fixes.append(
            T["sensor_msgs/msg/NavSatFix"](
                header=m.header(t, "gps", i), status=st, latitude=float("nan"),
                longitude=float("nan"), altitude=float("nan"),
                position_covariance=np.zeros(9), position_covariance_type=0,
            )
        )  # fmt: skip
    bag = tmp / "nofix.bag"
    with Writer(bag) as w:
        ci = w.add_connection("/imu/data", IMU, typestore=m.ts)
        cf = w.add_connection("/fix", "sensor_msgs/msg/NavSatFix", typestore=m.ts)
        for _, _, t, msg in imu_series(m, 20, rate_hz=10):
            w.write(ci, t, m.serialize(msg, IMU))
        for i, msg in enumerate(fixes):
            w.write(cf, T0_NS + i * 100_000_000 + 1, m.serialize(msg, "sensor_msgs/msg/NavSatFix"))
    cfg = config_file(tmp, "sensors:\n  topics:\n    gnss: /fix\n")
    return [
        "run",
        str(bag),
        "--out",
        str(out),
        "-c",
        str(cfg),
    ], r"nofix\.bag: topic /fix \(sensors\.topics\.gnss\): no fix in its 20 messages"


def _csv_pair(tmp: Path, imu: str, pro: str) -> Path:
    d = tmp / "csvrun"
    d.mkdir()
    (d / "imu_1.csv").write_text(imu)
    (d / "pro_1.csv").write_text(pro)
    return d


IMU_HEAD = "time,wx,wy,wz,ax,ay,az\n"
PRO_HEAD = "time,velL,velR,curL,curR\n"


def _imu_rows(n=100):
    return "".join(f"{0.02 * i:.2f},0,0,0,0,0,9.8\n" for i in range(n))


def _pro_rows(n=30, bad_row=None):
    return "".join(
        ("0.4,oops,0.5,5,5\n" if i == bad_row else f"{0.0667 * i:.4f},0.5,0.5,5,5\n")
        for i in range(n)
    )


def csv_non_numeric(tmp, out):
    d = _csv_pair(tmp, IMU_HEAD + _imu_rows(), PRO_HEAD + _pro_rows(bad_row=6))
    return [
        "run",
        str(d),
        "--out",
        str(out),
    ], r"pro_1\.csv: column velL, line 8: 'oops' is not a number"


def csv_swapped_columns(tmp, out):
    # time and az swapped in the IMU file: the "time" column holds 9.8 throughout
    rows = "".join(f"9.8,0,0,0,0,0,{0.02 * i:.2f}\n" for i in range(100))
    d = _csv_pair(tmp, IMU_HEAD + rows, PRO_HEAD + _pro_rows())
    return ["run", str(d), "--out", str(out)], r"imu: timestamps must increase; sample 1"


def csv_missing_column(tmp, out):
    d = _csv_pair(tmp, "time,wx,wy,wz,ax,ay\n0,0,0,0,0,0\n", PRO_HEAD + _pro_rows())
    return ["run", str(d), "--out", str(out)], r"imu_1\.csv: missing column\(s\) az"


def csv_without_pro(tmp, out):
    d = tmp / "lonely"
    d.mkdir()
    (d / "imu_3.csv").write_text(IMU_HEAD + _imu_rows())
    return ["run", str(d), "--out", str(out)], r"imu_3\.csv: no matching pro_3\.csv"


def empty_class_folder(tmp, out):
    (tmp / "dataset" / "GRAVEL").mkdir(parents=True)
    return [
        "eval",
        "classifier",
        str(tmp / "dataset"),
        "--out",
        str(out),
    ], r"dataset: not a recognised input"


def model_of_other_sets(tmp, out):
    import pandas as pd

    from furrow.classify.model import TerrainClassifier
    from furrow.classify.persist import save_model
    from furrow.features.colour import COLOUR_FEATURES

    rng = np.random.default_rng(0)
    t = pd.DataFrame(rng.standard_normal((40, len(COLOUR_FEATURES))), columns=COLOUR_FEATURES)
    t["valid_colour"] = True
    t["label"] = ["a", "b"] * 20
    model = TerrainClassifier("colour").fit(t)
    save_model(model, tmp / "colour_model")
    d = _csv_pair(tmp, IMU_HEAD + _imu_rows(300), PRO_HEAD + _pro_rows(90))
    args = ["classify", str(d), "--model", str(tmp / "colour_model"), "--out", str(out)]
    return args, r"the data lack the model's feature set\(s\) colour"


def missing_model(tmp, out):
    d = _csv_pair(tmp, IMU_HEAD + _imu_rows(300), PRO_HEAD + _pro_rows(90))
    return ["classify", str(d), "--model", str(tmp / "nomodel"), "--out", str(out)], r"nomodel"


def unknown_feature_set(tmp, out):
    d = _csv_pair(tmp, IMU_HEAD + _imu_rows(300), PRO_HEAD + _pro_rows(90))
    return ["train", str(d), "-f", "colourr", "--out", str(out)], r"unknown feature set 'colourr'"


def unknown_protocol(tmp, out):
    return [
        "eval",
        "classifier",
        str(tmp),
        "--protocol",
        "loo",
        "--out",
        str(out),
    ], r"--protocol loo: use one of kfold, grouped, holdout"


def out_is_a_file(tmp, out):
    target = tmp / "results.txt"
    target.write_text("not a folder\n")
    d = _csv_pair(tmp, IMU_HEAD + _imu_rows(300), PRO_HEAD + _pro_rows(90))
    return ["run", str(d), "--out", str(target)], r"results\.txt: exists and is not a folder"


def tum_bad_columns(tmp, out):
    (tmp / "est.txt").write_text("0 0 0 0 0 0 1\n1 1 0 0 0 0 1\n")
    (tmp / "ref.txt").write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n")
    args = [
        "eval",
        "trajectory",
        str(tmp / "est.txt"),
        "--ref",
        str(tmp / "ref.txt"),
        "--out",
        str(out / "x.json"),
    ]
    return args, r"est\.txt.*8"


def kitti_without_images(tmp, out):
    k = tmp / "kitti"
    k.mkdir()
    (k / "calib.txt").write_text(" ".join(["1"] * 12) + "\n" + " ".join(["1"] * 12) + "\n")
    return ["run", str(k), "--out", str(out)], r"no image_l/image_r"


def study_bad_level(tmp, out):
    return ["study", "slip", str(tmp), "--level", "1.5", "--out", str(out)], r"--level 1\.5"


CASES: dict[str, Case] = {
    **{f"bag_{name}": _from_bad_inputs(name) for name in sorted(BAD_INPUTS)},
    "config_misspelt_key": misspelt_key,
    "config_yaml_syntax": yaml_syntax,
    "config_bad_value": bad_value,
    "config_unknown_vehicle_preset": unknown_preset,
    "truncated_mcap": truncated_mcap,
    "ros2_folder_without_metadata": ros2_without_metadata,
    "empty_bag_file": empty_bag_file,
    "duplicate_timestamps": duplicate_stamps,
    "clock_jump_of_hours": clock_jump,
    "image_size_changes": image_size_changes,
    "camera_info_fx_zero": camera_fx_zero,
    "nan_encoder_rates": nan_encoder,
    "imu_at_1_hz": imu_one_hz,
    "gnss_no_fix_throughout": gnss_no_fix,
    "csv_non_numeric": csv_non_numeric,
    "csv_swapped_columns": csv_swapped_columns,
    "csv_missing_column": csv_missing_column,
    "csv_imu_without_pro": csv_without_pro,
    "empty_class_folder": empty_class_folder,
    "model_trained_on_other_sets": model_of_other_sets,
    "model_folder_missing": missing_model,
    "unknown_feature_set": unknown_feature_set,
    "unknown_protocol": unknown_protocol,
    "out_names_an_existing_file": out_is_a_file,
    "tum_file_with_7_columns": tum_bad_columns,
    "kitti_folder_without_images": kitti_without_images,
    "study_level_out_of_range": study_bad_level,
}


def _earlier(out: Path) -> dict[str, str]:
    out.mkdir(parents=True, exist_ok=True)
    for name, text in EARLIER.items():
        (out / name).write_text(text)
    return _listing(out)


def _listing(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(folder.iterdir())}


def _one_line(code: int, err: str, pattern: str) -> None:
    assert code == 1, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("furrow: error: "), lines[0]
    assert re.search(pattern, lines[0]), lines[0]


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input(case, tmp_path, capsys, monkeypatch):
    out = tmp_path / "earlier_out"
    before = _earlier(out)
    args, pattern = CASES[case](tmp_path, out)
    capsys.readouterr()  # what making the input logged
    code, _, err = run_cli(["-q", *args], capsys, monkeypatch)
    _one_line(code, err, pattern)
    assert _listing(out) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".earlier_out.tmp-")]


# --------------------------------------------------------------------------- own processes


def _default_sigint() -> None:
    # a background job of a non-interactive shell starts with SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler: give the child the default disposition
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _furrow(*args: str, prefix: tuple[str, ...] = (), **kw) -> subprocess.Popen:
    env = {**os.environ, "COLUMNS": "200", **kw.pop("env", {})}
    kw.setdefault("preexec_fn", _default_sigint)
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "furrow.cli", "-q", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **kw,
    )


def test_full_disk(data_root, tmp_path):
    """A file size limit (``ulimit -f``) as a full disk: writing fails with EFBIG."""
    run = good_csv_run(tmp_path, data_root)
    out = tmp_path / "earlier_out"
    before = _earlier(out)

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (16 * 1024, 16 * 1024))

    proc = _furrow("run", str(run), "--out", str(out), preexec_fn=limit)
    _, err = proc.communicate(timeout=600)
    _one_line(proc.returncode, err, r"earlier_out.*cannot write.*File too large")
    assert _listing(out) == before
    assert not list(tmp_path.glob(".earlier_out.tmp-*"))


def test_sigint_mid_run(data_root, tmp_path):
    """Ctrl-C while the run works: one line, the conventional 130 (128 + SIGINT; a shell
    script tells an interruption from a failure by it), the earlier output intact."""
    run = good_csv_run(tmp_path, data_root)
    out = tmp_path / "earlier_out"
    before = _earlier(out)
    proc = _furrow("run", str(run), "--out", str(out))
    deadline = time.monotonic() + 300
    while not list(tmp_path.glob(".earlier_out.tmp-*")) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert list(tmp_path.glob(".earlier_out.tmp-*")), "the run never started writing"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "furrow: interrupted" and "Traceback" not in err
    assert _listing(out) == before
    assert not list(tmp_path.glob(".earlier_out.tmp-*"))


def test_two_runs_writing_one_out(data_root, tmp_path):
    run = good_csv_run(tmp_path, data_root, "PLOUGHED", 4)  # 68 patches: holds the lock longer
    out = tmp_path / "earlier_out"
    _earlier(out)
    a = _furrow("run", str(run), "--out", str(out))
    deadline = time.monotonic() + 300
    while not (tmp_path / ".earlier_out.lock").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    b = _furrow("run", str(run), "--out", str(out))
    _, err_b = b.communicate(timeout=600)
    _, err_a = a.communicate(timeout=600)
    assert a.returncode == 0, err_a
    _one_line(b.returncode, err_b, r"earlier_out: another furrow process \(pid \d+\) is writing")
    files = {p.name for p in out.iterdir()}
    assert {"metrics.json", "patches.csv", "states.csv", "config.yaml"} <= files  # a's, whole
    assert not (tmp_path / ".earlier_out.lock").exists()


def test_read_only_output_folder(data_root, tmp_path):
    """--out inside a folder the user cannot write (as root: without the capabilities that
    override file permissions, through util-linux's setpriv)."""
    prefix: tuple[str, ...] = ()
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv: permissions cannot bind")
        prefix = ("setpriv", "--bounding-set", "-dac_override,-dac_read_search,-fowner", "--")
    run = good_csv_run(tmp_path, data_root)
    ro = tmp_path / "ro"
    out = ro / "earlier_out"
    before = _earlier(out)
    os.chmod(ro, 0o555)
    try:
        proc = _furrow("run", str(run), "--out", str(out), prefix=prefix)
        _, err = proc.communicate(timeout=600)
    finally:
        os.chmod(ro, 0o755)
    _one_line(
        proc.returncode, err, r"earlier_out: cannot create the output folder.*Permission denied"
    )
    assert _listing(out) == before
    assert sorted(p.name for p in ro.iterdir()) == ["earlier_out"]


def test_the_suite_is_large_enough():
    own_processes = 4  # full disk, SIGINT, two writers, read-only folder
    assert len(CASES) + own_processes >= 30
