"""The I/O fuzz harness of issue 27: cases over ``mgddf`` commands, flags, task files, records
and sweep specs, each run as a subprocess whose outcome, peak memory and end are judged.

A case (:class:`Case`) is a command line plus the files it needs (made in a fresh folder by
``setup``) and what may come of it:

* ``ok``: exit 0, no traceback, stderr only the package's warning lines, and ``check`` (the
  result is right: JSON strict, an output file that loads, ...) passes;
* ``refused``: exit 2 and exactly one line on stderr, ``mgddf...: error: ...``;
* ``limit``: exit 1 and exactly one line on stderr (a hard limit crossed in the run);
* ``any``: one of those (a mutation whose verdict depends on the value drawn).

Every case must end in one of its allowed outcomes within :data:`TIMEOUT_S` (a hang detector,
never a speed assertion) and under :data:`MAX_RSS` of peak resident memory (the child's
``ru_maxrss`` from ``os.wait4``). The child runs under an address-space limit
(:data:`AS_LIMIT`) so that a blow-up is a failed case, not the machine's OOM killer.

The cases are generated from a fixed seed (:func:`generate`): the issue's own examples first,
then seeded mutations of each kind.
"""

from __future__ import annotations

import json
import os
import random
import re
import resource
import signal
import struct
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TIMEOUT_S = 60.0  # hang detector only
MAX_RSS = 2 << 30  # bytes of peak resident memory a case may use
AS_LIMIT = 12 << 30  # address space of a child (numba and MuJoCo reserve a few GiB)
ERROR_LINE = re.compile(r"^mgddf[\w .-]*: error: \S")
LIMIT_LINE = re.compile(r"^mgddf[\w .-]*: limit crossed: \S")
WARNING_LINE = re.compile(r"^mgddf:\d+: \w*Warning: \S")  # the package's one-line warnings
ROOT = Path(__file__).resolve().parents[1]
URDF = ROOT / "robots" / "humanoid_upper_body.urdf"


@dataclass
class Case:
    name: str
    argv: list[str]
    expect: str = "any"  # ok | refused | limit | any | okrefused
    setup: Callable[[Path], None] | None = None
    check: Callable[[Path, str], str | None] | None = None  # (folder, stdout) -> why not right
    kind: str = "flags"


@dataclass
class Outcome:
    case: str
    rc: int | None
    stderr: list[str]
    stdout: str
    seconds: float
    rss: int
    verdict: str = ""
    why: str = ""
    extra: dict = field(default_factory=dict)

    def line(self) -> str:
        last = self.stderr[-1][:150] if self.stderr else ""
        return (f"{self.case}: rc={self.rc} rss={self.rss / 2**20:.0f}MiB "
                f"t={self.seconds:.1f}s {self.verdict} {self.why} | {last}")


def _limits() -> None:
    os.setsid()
    resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))


def run_case(case: Case, folder: Path, timeout: float = TIMEOUT_S) -> Outcome:
    """Run ``case`` in ``folder`` (its setup first) and judge it."""
    folder.mkdir(parents=True, exist_ok=True)
    if case.setup is not None:
        case.setup(folder)
    out, err = folder / ".stdout", folder / ".stderr"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MGDDF_NO_BROWSER": "1",
           "BROWSER": "/bin/false"}
    env.pop("DISPLAY", None)
    argv = [sys.executable, "-m", "mgddf_pin.commands.cli", *case.argv]
    t0 = time.monotonic()
    with open(out, "wb") as fo, open(err, "wb") as fe:
        proc = subprocess.Popen(argv, cwd=folder, stdout=fo, stderr=fe,
                                stdin=subprocess.DEVNULL, env=env, preexec_fn=_limits)
    rc, rss, hung = None, 0, False
    while True:
        pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            rc = os.waitstatus_to_exitcode(status)
            rss = ru.ru_maxrss * 1024
            proc.returncode = rc
            break
        if time.monotonic() - t0 > timeout:
            hung = True
            os.killpg(proc.pid, signal.SIGKILL)
            _, status, ru = os.wait4(proc.pid, 0)
            rss = ru.ru_maxrss * 1024
            proc.returncode = -9
            break
        time.sleep(0.02)
    seconds = time.monotonic() - t0
    stderr = err.read_text(errors="replace").splitlines()
    stdout = out.read_text(errors="replace")
    o = Outcome(case.name, rc, stderr, stdout, seconds, rss)
    judge(case, o, folder, hung)
    return o


def judge(case: Case, o: Outcome, folder: Path, hung: bool) -> None:
    text = "\n".join(o.stderr)
    if hung:
        o.verdict, o.why = "bad", f"hang (> {TIMEOUT_S:g} s)"
        return
    if o.rss > MAX_RSS:
        o.verdict, o.why = "bad", f"memory {o.rss / 2**30:.2f} GiB"
        return
    if "Traceback" in text:
        o.verdict, o.why = "bad", "traceback"
        return
    if o.rc == 0:
        extra = [s for s in o.stderr if not WARNING_LINE.match(s)]
        if extra:
            o.verdict, o.why = "bad", "exit 0 with stderr lines"
        elif case.expect not in ("ok", "any", "okrefused"):
            o.verdict, o.why = "bad", f"exit 0, expected {case.expect}"
        else:
            why = case.check(folder, o.stdout) if case.check else None
            o.verdict, o.why = ("bad", f"wrong result: {why}") if why else ("ok", "")
        return
    if o.rc in (1, 2):
        kind = "refused" if o.rc == 2 else "limit"
        pattern = ERROR_LINE if o.rc == 2 else LIMIT_LINE
        lines = [s for s in o.stderr if not WARNING_LINE.match(s)]
        if len(lines) != 1 or not pattern.match(lines[0]):
            o.verdict, o.why = "bad", f"exit {o.rc} with {len(lines)} stderr lines"
        elif case.expect not in (kind, "any") and not (case.expect == "okrefused"
                                                       and kind == "refused"):
            o.verdict, o.why = "bad", f"{kind}, expected {case.expect}"
        else:
            o.verdict = kind
        return
    o.verdict, o.why = "bad", f"exit code {o.rc}"


# --------------------------------------------------------------------------- checks
def strict_json(text: str) -> object:
    def no_constant(name):
        raise ValueError(f"{name} is not JSON")
    return json.loads(text, parse_constant=no_constant)


def check_json(folder: Path, stdout: str) -> str | None:
    try:
        strict_json(stdout)
    except ValueError as exc:
        return f"stdout is not strict JSON ({exc})"
    return None


def check_file(name: str) -> Callable[[Path, str], str | None]:
    def check(folder: Path, stdout: str) -> str | None:
        p = folder / name
        if not p.exists() or (p.is_file() and p.stat().st_size == 0):
            return f"{name} not written"
        return None
    return check


def check_record(name: str) -> Callable[[Path, str], str | None]:
    def check(folder: Path, stdout: str) -> str | None:
        from mgddf_pin.io.record import Trajectory
        p = folder / name
        try:
            Trajectory.load(p)
        except Exception as exc:  # noqa: BLE001 - the verdict names it
            return f"{name} does not load ({exc})"
        return None
    return check


def both(*checks):
    def check(folder, stdout):
        for c in checks:
            why = c(folder, stdout)
            if why:
                return why
        return None
    return check


# --------------------------------------------------------------------------- records
_BASE: dict[str, np.ndarray] | None = None


def base_record() -> dict[str, np.ndarray]:
    """The arrays of a short real run (0.02 s, 20 steps) of the embedded humanoid."""
    global _BASE
    if _BASE is None:
        cache = Path(os.environ.get("TMPDIR", "/tmp")) / f"mgddf-fuzzio-base-{os.getuid()}.npz"
        if not cache.exists():
            tmp = cache.with_suffix(f".{os.getpid()}.npz")
            subprocess.run([sys.executable, "-m", "mgddf_pin.commands.cli", "run",
                            "--duration", "0.02",
                            "--out", str(tmp)], check=True, capture_output=True, cwd=ROOT)
            os.replace(tmp, cache)
        with np.load(cache, allow_pickle=False) as z:
            _BASE = {k: z[k] for k in z.files}
    return dict(_BASE)


def write_npz(path: Path, arrays: dict[str, object]) -> None:
    np.savez(path, **arrays)


def npy_bytes_claiming(shape: tuple[int, ...], dtype: str = "<f8", body: bytes = b"") -> bytes:
    """An .npy member whose header claims ``shape`` but holds only ``body``."""
    header = repr({"descr": dtype, "fortran_order": False, "shape": shape}).encode()
    header += b" " * (-(len(header) + 11) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + body


def record_with_member(path: Path, name: str, data: bytes, compress: bool = False) -> None:
    arrays = base_record()
    arrays.pop(name, None)
    np.savez(path, **arrays)
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "a", compression=mode) as z:
        z.writestr(f"{name}.npy", data)


def zip_bomb(path: Path, member: str = "q", gib: float = 1.7) -> None:
    """A record whose ``member`` is ``gib`` GiB of zeros deflated to a few MB (made once, then
    copied). The cache is written under a name of this process and thread, then renamed: two
    cases of one run may make it at once (the fuzz test runs cases on two threads)."""
    import shutil
    import threading

    cache = (Path(os.environ.get("TMPDIR", "/tmp"))
             / f"mgddf-fuzzio-bomb-{os.getuid()}-{member}-{gib}.npz")
    if not cache.exists():
        tmp = cache.with_suffix(f".{os.getpid()}-{threading.get_ident()}.npz")
        _zip_bomb(tmp, member, gib)
        os.replace(tmp, cache)
    shutil.copyfile(cache, path)


def _zip_bomb(path: Path, member: str, gib: float) -> None:
    n = int(gib * 2**30) // 8 // 14 * 14
    header = npy_bytes_claiming((n // 14, 14))
    arrays = base_record()
    arrays.pop(member, None)
    np.savez(path, **arrays)
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as z, \
            z.open(f"{member}.npy", "w", force_zip64=True) as f:
        f.write(header)
        chunk = bytes(1 << 24)
        left = n * 8
        while left > 0:
            f.write(chunk[:min(left, len(chunk))])
            left -= len(chunk)


def mutated_record(**changes) -> Callable[[Path], None]:
    def setup(folder: Path) -> None:
        arrays = base_record()
        for k, v in changes.items():
            if v is None:
                arrays.pop(k, None)
            else:
                arrays[k] = v(arrays[k]) if callable(v) else v
        write_npz(folder / "r.npz", arrays)
    return setup


RECORD_MUTATIONS: dict[str, Callable[[Path], None]] = {
    "meta_list": mutated_record(meta=np.array("[1, 2]")),
    "meta_number": mutated_record(meta=np.array("3.5")),
    "meta_not_json": mutated_record(meta=np.array("{not json")),
    "meta_missing": mutated_record(meta=None),
    "q_1d": mutated_record(q=lambda q: q[:, 0].copy()),
    "q_complex": mutated_record(q=lambda q: q.astype(complex)),
    "q_strings": mutated_record(q=lambda q: q.astype(str)),
    "q_transposed": mutated_record(q=lambda q: q.T.copy()),
    "q_empty": mutated_record(q=lambda q: q[:0].copy()),
    "q_inf": mutated_record(q=lambda q: np.where(np.arange(q.size).reshape(q.shape) == 5,
                                                 np.inf, q)),
    "q_nan": mutated_record(q=lambda q: q * np.nan),
    "q_int": mutated_record(q=lambda q: q.astype(np.int64)),
    "q_missing": mutated_record(q=None),
    "t_backwards": mutated_record(t=lambda t: t[::-1].copy()),
    "t_nan": mutated_record(t=lambda t: np.where(np.arange(t.size) == 3, np.nan, t)),
    "t_short": mutated_record(t=lambda t: t[:-3].copy()),
    "t_2d": mutated_record(t=lambda t: t[:, None].copy()),
    "t_huge": mutated_record(t=lambda t: t * 1e300),
    "qd_short": mutated_record(qd=lambda a: a[:-2].copy()),
    "p_des_shape": mutated_record(p_des=lambda a: a.reshape(len(a), 6).copy()),
    "p_act_nan": mutated_record(p_act=lambda a: a * np.nan),
    "joint_names_short": mutated_record(joint_names=lambda a: a[:-1].copy()),
    "joint_names_numbers": mutated_record(joint_names=lambda a: np.arange(len(a))),
    "q_min_shape": mutated_record(q_min=lambda a: a[:3].copy()),
    "relaxed_float": mutated_record(relaxed=lambda a: a.astype(float) + 0.5),
    "step_us_missing": mutated_record(step_us=None),
    "extra_array": mutated_record(extra=np.zeros(3)),
    "R_act_shape": mutated_record(R_act=lambda a: a[:, :, :2].copy()),
}


def _claim_huge(folder: Path) -> None:
    record_with_member(folder / "r.npz", "q", npy_bytes_claiming((10**12, 14)))


def _claim_negative(folder: Path) -> None:
    record_with_member(folder / "r.npz", "q", npy_bytes_claiming((-1, 14)))


def _object_dtype(folder: Path) -> None:
    record_with_member(folder / "r.npz", "q", npy_bytes_claiming((2, 14), "|O", b"\x80\x04N."))


def _bad_header(folder: Path) -> None:
    record_with_member(folder / "r.npz", "q", b"\x93NUMPY\x01\x00\x10\x00{'descr': <f8}\n")


def _truncated(folder: Path) -> None:
    write_npz(folder / "full.npz", base_record())
    data = (folder / "full.npz").read_bytes()
    (folder / "r.npz").write_bytes(data[:len(data) // 2])


def _bomb(folder: Path) -> None:
    zip_bomb(folder / "r.npz")


RECORD_MUTATIONS.update({
    "claims_1e12_rows": _claim_huge, "claims_negative": _claim_negative,
    "object_dtype": _object_dtype, "bad_npy_header": _bad_header, "truncated": _truncated,
    "zip_bomb": _bomb,
    "not_a_zip": lambda f: (f / "r.npz").write_text("hello"),
    "empty_file": lambda f: (f / "r.npz").write_bytes(b""),
    "csv_file": lambda f: (f / "r.npz").write_text("t,q\n0,1\n"),
    "a_folder": lambda f: (f / "r.npz").mkdir(),
})
GOOD_RECORD = "good"
RECORD_MUTATIONS[GOOD_RECORD] = mutated_record()
BENIGN_RECORDS = {GOOD_RECORD, "extra_array", "q_int", "step_us_missing"}


# --------------------------------------------------------------------------- the issue's cases
def _write(name: str, text: str) -> Callable[[Path], None]:
    def setup(folder: Path) -> None:
        (folder / name).write_text(text)
    return setup


def _existing_file(name: str) -> Callable[[Path], None]:
    return _write(name, "x")


def _mkdir(name: str) -> Callable[[Path], None]:
    def setup(folder: Path) -> None:
        (folder / name).mkdir()
    return setup


def _chain(*setups):
    def setup(folder):
        for s in setups:
            if s is not None:
                s(folder)
    return setup


TASK = f"""[robot]
urdf = "{URDF}"
left_frame = "L_hand"
right_frame = "R_hand"
[trajectory]
kind = "ball_catch"
duration = 0.02
amplitude = 0.01
"""
SWEEP_SMALL = """robots = ["humanoid"]
methods = ["mgddf"]
starts = 0
goals = 0
[parameters]
duration = 0.02
{extra}
"""


def sweep_spec(extra: str = "", head: str = "") -> Callable[[Path], None]:
    return _write("s.toml", head + SWEEP_SMALL.format(extra=extra))


def _parquet_corrupt(folder: Path) -> None:
    (folder / "s.toml").write_text(SWEEP_SMALL.format(extra=""))
    (folder / "out" / "parts").mkdir(parents=True)
    (folder / "out" / "parts" / "part-00000.parquet").write_bytes(b"PAR1garbage")


RUN = ["run", "--duration", "0.02"]
FRAMES = ["--left-frame", "L_hand", "--right-frame", "R_hand"]
REC = "r.npz"


def issue_cases() -> list[Case]:
    """The examples of issue 27, each with the outcome the issue asks for."""
    rec = RECORD_MUTATIONS
    deep = "x = " + "[" * 5000 + "]" * 5000 + "\n"
    c = [
        Case("run_out_missing_dir", [*RUN, "--out", "/nonexistent/dir/x.npz"], "refused"),
        Case("run_out_proc", [*RUN, "--out", "/proc/x.npz"], "refused"),
        Case("run_html_missing_dir", [*RUN, "--html", "nodir/x.html"], "refused"),
        Case("sim_out_missing_dir", ["sim", "--duration", "0.02", "--out", "nodir/x.npz"],
             "refused"),
        Case("run_toml_deep", ["run", "t.toml"], "refused", _write("t.toml", deep), kind="task"),
        Case("export_rate_tiny", ["export", REC, "--out", "x.csv", "--rate", "1e-300"], "ok",
             rec[GOOD_RECORD], check_file("x.csv"), kind="records"),
        Case("export_mcap_start_huge", ["export", REC, "--out", "s.mcap", "--start-time",
                                        "1e300"], "refused", rec[GOOD_RECORD], kind="records"),
        *[Case(f"replay_{m}", ["replay", REC, "--html", "x.html"], "refused", rec[m],
               kind="records")
          for m in ("meta_list", "meta_number", "q_1d", "q_complex", "q_strings",
                    "q_transposed", "q_empty", "t_backwards", "q_inf", "t_nan", "t_short",
                    "p_des_shape", "zip_bomb")],
        Case("replay_html_missing_dir", ["replay", REC, "--html", "nodir/x.html"], "refused",
             rec[GOOD_RECORD], kind="records"),
        Case("replay_html_onto_dir", ["replay", REC, "--html", "d"], "refused",
             _chain(rec[GOOD_RECORD], _mkdir("d")), kind="records"),
        Case("replay_html_proc", ["replay", REC, "--html", "/proc/x.html"], "refused",
             rec[GOOD_RECORD], kind="records"),
        Case("sweep_out_proc", ["sweep", "s.toml", "--out", "/proc/x", "--threads",
                                "--no-progress"], "refused", sweep_spec(), kind="sweep"),
        Case("sweep_out_file", ["sweep", "s.toml", "--out", "f", "--threads", "--no-progress"],
             "refused", _chain(sweep_spec(), _existing_file("f")), kind="sweep"),
        Case("sweep_resume_corrupt_part", ["sweep", "s.toml", "--out", "out", "--resume",
                                           "--threads", "--no-progress"], "any",
             _parquet_corrupt, kind="sweep"),
        Case("run_duration_1e6_every_1e9", ["run", "--duration", "1e6", "--record-every",
                                            "1000000000"], "refused"),
        Case("export_claims_1e12", ["export", REC, "--out", "x.csv"], "refused",
             rec["claims_1e12_rows"], kind="records"),
        Case("replay_claims_1e12", ["replay", REC, "--html", "x.html"], "refused",
             rec["claims_1e12_rows"], kind="records"),
        Case("replay_fps_1e9", ["replay", REC, "--html", "x.html", "--fps", "1e9"], "refused",
             rec[GOOD_RECORD], kind="records"),
        Case("sweep_starts_1e9", ["sweep", "s.toml", "--out", "out", "--threads",
                                  "--no-progress"], "refused",
             _write("s.toml", SWEEP_SMALL.replace("starts = 0", "starts = 1000000000")
                    .format(extra="")), kind="sweep"),
        Case("export_zip_bomb", ["export", REC, "--out", "x.csv"], "refused", rec["zip_bomb"],
             kind="records"),
        Case("sim_timestep_1e-9", ["sim", "--timestep", "1e-9", "--duration", "0.2"],
             "refused"),
        Case("sweep_kappa_num_1e6", ["sweep", "s.toml", "--out", "out", "--threads",
                                     "--no-progress"], "refused",
             sweep_spec("kappa = {min = 0.5, max = 0.9, num = 1000000}"), kind="sweep"),
        Case("sweep_3000x3000", ["sweep", "s.toml", "--out", "out", "--threads",
                                 "--no-progress"], "refused",
             sweep_spec("kappa = {min = 0.5, max = 0.9, num = 3000}\n"
                        "nu = {min = 1, max = 4, num = 3000}"), kind="sweep"),
        Case("sweep_workers_1000", ["sweep", "s.toml", "--out", "out", "--workers", "1000",
                                    "--no-progress"], "refused", sweep_spec(), kind="sweep"),
        Case("run_robot_empty", ["run", "--robot", "", "--duration", "0.02"], "refused"),
        Case("run_out_dir", [*RUN, "--out", "d"], "refused", _mkdir("d")),
        Case("run_amplitude_1e300_json", ["run", "--duration", "0.02", "--amplitude", "1e300",
                                          "--json"], "okrefused", check=check_json),
        *[Case(f"export_{m}", ["export", REC, "--out", "x.csv"], "refused", rec[m],
               kind="records")
          for m in ("q_nan", "q_inf", "q_complex", "q_strings", "t_backwards")],
        Case("run_urdf_origin_nan", ["run", "--urdf", "bad.urdf", *FRAMES, "--duration", "0.02"],
             "refused", _urdf_with("origin_nan"), kind="task"),
        Case("run_urdf_zero_axis", ["run", "--urdf", "bad.urdf", *FRAMES, "--duration", "0.02"],
             "refused", _urdf_with("zero_axis"), kind="task"),
        Case("run_posture_and_posture_deg", ["run", "t.toml"], "refused",
             _write("t.toml", TASK + "[robot.posture]\ntorso_yaw = 0.1\n"
                    "[robot.posture_deg]\ntorso_yaw = 5.0\n"), kind="task"),
        Case("sim_push_beyond_effort", ["sim", "--duration", "0.3", "--push",
                                        "0.05:L_wrist_roll:100:0.05", "--json"], "any",
             check=check_json),
        Case("sweep_out_nonexistent_parents", ["sweep", "s.toml", "--out",
                                               "/nonexistent/a/b", "--threads",
                                               "--no-progress"], "refused", sweep_spec(),
             kind="sweep"),
    ]
    return c


def _urdf_with(what: str) -> Callable[[Path], None]:
    def setup(folder: Path) -> None:
        text = URDF.read_text()
        if what == "origin_nan":
            i = text.index('<joint name="L_elbow"')
            j = text.index("<origin", i)
            k = text.index("xyz=", j)
            end = text.index('"', k + 5)
            text = text[:k] + 'xyz="0 nan 0' + text[end:]
        elif what == "zero_axis":
            i = text.index('<joint name="L_elbow"')
            j = text.index("<axis", i)
            end = text.index("/>", j)
            text = text[:j] + '<axis xyz="0 0 0"' + text[end:]
        (folder / "bad.urdf").write_text(text)
    return setup


# --------------------------------------------------------------------------- seeded mutations
NASTY_NUMBERS = ["nan", "inf", "-inf", "-1", "0", "-0.0", "1e300", "1e-300", "5e-324", "",
                 "abc", "1e400", "0x10", "1_000", " 1", "--", "1e6", "99999999999999999999"]


def ci_cases(seed: int = 0) -> list[Case]:
    """The suite's representative set: the issue's cases, 8 record mutations (export and
    replay alternately) and 4 seeded mutations of each other kind (flags, task files, sweep
    specs, output paths), drawn from the full set."""
    rng = random.Random(seed)
    full = generate(seed)
    issue = {c.name for c in issue_cases()}
    out = [c for c in full if c.name in issue]
    recs = [c for c in full if c.name.startswith("rec_")]
    out += rng.sample(recs, 8)
    for prefix in ("flags_", "task_", "sweep_", "out_"):
        pool = [c for c in full if c.name.startswith(prefix)]
        out += rng.sample(pool, 4)
    return out


def generate(seed: int = 0, n_random: int = 330) -> list[Case]:
    """The issue's cases, every record mutation through ``export`` and ``replay``, then
    ``n_random`` seeded mutations of flags, task files and sweep specs."""
    rng = random.Random(seed)
    cases = issue_cases()
    for m in sorted(RECORD_MUTATIONS):
        expect = "ok" if m in BENIGN_RECORDS else "refused"
        cases.append(Case(f"rec_export_{m}", ["export", REC, "--out", "x.csv"], expect,
                          RECORD_MUTATIONS[m], check_file("x.csv") if expect == "ok" else None,
                          kind="records"))
        cases.append(Case(f"rec_replay_{m}", ["replay", REC, "--html", "x.html"], expect,
                          RECORD_MUTATIONS[m], check_file("x.html") if expect == "ok" else None,
                          kind="records"))
    makers = [_flag_case, _task_case, _sweep_case, _output_case]
    for i in range(n_random):
        cases.append(makers[i % len(makers)](rng, i))
    return cases


RUN_FLAGS = ["--rho", "--N", "--kappa", "--nu", "--dt", "--gain", "--accel-max",
             "--orientation-weight", "--relative-weight", "--security-distance",
             "--influence-distance", "--collision-gain", "--amplitude", "--record-every"]
SIM_FLAGS = ["--timestep", "--bandwidth", "--damping-ratio", "--armature", "--joint-damping",
             "--noise", "--delay", "--drop", "--force-scale", "--seed"]
EXPORT_FLAGS = ["--rate", "--start-time"]
REPLAY_FLAGS = ["--fps", "--speed"]
WORDS = ["", "x", "mvn", "rmp", "mke", "gddf", "mgddf", "mgddf-safe", "daqp", "proxsuite",
         "soft", "hard", "off", "auto", "neutral", "talos", "\x00", "é", "a" * 300]


def _value(rng: random.Random) -> str:
    r = rng.random()
    if r < 0.5:
        return rng.choice(NASTY_NUMBERS)
    if r < 0.8:
        return repr(10.0 ** rng.uniform(-12, 12) * rng.choice([1, -1, 1]))
    return str(rng.choice([0, 1, 2, 3, 7, 10, 100, 10**6, 10**9, -5]))


def _flag_case(rng: random.Random, i: int) -> Case:
    cmd = rng.choice(["run", "run", "sim", "export", "replay"])
    if cmd in ("run", "sim"):
        argv = [cmd, "--duration", rng.choice(["0.01", "0.02", "0.03"]), "--json"]
        pool = RUN_FLAGS[:-1] + (SIM_FLAGS if cmd == "sim" else ["--record-every"])
        for _ in range(rng.randint(1, 3)):
            flag = rng.choice(pool)
            argv += [flag, _value(rng)]
        if rng.random() < 0.3:
            argv += [rng.choice(["--scheme", "--method", "--solver", "--orientation",
                                 "--relative", "--start", "--robot"]), rng.choice(WORDS)]
        if rng.random() < 0.1:
            argv += ["--" + rng.choice(["kapa", "rhoo", "durration", "x"]), "1"]
        return Case(f"flags_{i}_{cmd}", argv, "any", check=check_json)
    setup = RECORD_MUTATIONS[GOOD_RECORD]
    if cmd == "export":
        out = rng.choice(["x.csv", "x.mcap", "x.bag", "x", "/proc/x.csv", "nodir/x.csv", "."])
        argv = ["export", REC, "--out", out]
        for _ in range(rng.randint(1, 2)):
            argv += [rng.choice(EXPORT_FLAGS), _value(rng)]
        return Case(f"flags_{i}_export", argv, "any", setup, kind="flags")
    argv = ["replay", REC, "--html", rng.choice(["x.html", "/proc/x.html", "nodir/x.html",
                                                  ".", "x"])]
    for _ in range(rng.randint(1, 2)):
        argv += [rng.choice(REPLAY_FLAGS), _value(rng)]
    return Case(f"flags_{i}_replay", argv, "any", setup, kind="flags")


TASK_VALUES = ["0.02", "-1", "nan", "inf", "1e300", '"x"', "[]", "{}", "true", "[1, 2]",
               "0", "1e-300", '""', "{ a = 1 }", "[[1, 2, 3]]"]
TASK_KEYS = {
    "robot": ["urdf", "name", "left_frame", "right_frame", "start", "root_joint",
              "package_dirs", "bogus"],
    "trajectory": ["kind", "duration", "amplitude", "times", "left", "right", "bogus"],
    "planner": ["rho", "N", "kappa", "nu", "dt", "scheme", "method", "solver", "gain"],
    "robot.posture": ["torso_yaw", "L_elbow", "nope"],
    "robot.posture_deg": ["torso_yaw", "L_elbow"],
    "gesture": ["L_elbow", "R_elbow", "nope"],
    "collision": ["enabled", "ignore", "security_distance"],
    "limits.acceleration": ["L_elbow", "default"],
}


def _task_case(rng: random.Random, i: int) -> Case:
    lines = TASK.splitlines()
    r = rng.random()
    if r < 0.15:  # deep nesting or a huge file
        depth = rng.choice([50, 500, 5000, 100000])
        text = TASK + "x = " + "[" * depth + "]" * depth + "\n"
        if rng.random() < 0.5:
            text = TASK + "[robot.posture]\n" + "".join(
                f"j{k} = {k}\n" for k in range(rng.choice([10, 10000])))
        return Case(f"task_{i}_deep", ["run", "t.toml", "--json"], "any", _write("t.toml", text),
                    check_json, kind="task")
    tables: dict[str, list[str]] = {}
    for _ in range(rng.randint(1, 3)):
        table = rng.choice(list(TASK_KEYS))
        key = rng.choice(TASK_KEYS[table])
        tables.setdefault(table, []).append(f"{key} = {rng.choice(TASK_VALUES)}")
    body = []
    for line in lines:  # the base task with its own tables' keys replaced
        body.append(line)
    text = "\n".join(body) + "\n"
    for table, items in tables.items():
        if table in ("robot", "trajectory"):
            # override inside the table: rewrite the table whole
            head = f"[{table}]"
            start = text.index(head)
            nxt = text.find("\n[", start + 1)
            block = text[start:nxt if nxt >= 0 else len(text)]
            keys = {it.split(" = ")[0] for it in items}
            kept = [ln for ln in block.splitlines()[1:] if ln.split(" = ")[0] not in keys]
            new = "\n".join([head, *kept, *items]) + "\n"
            text = text.replace(block, new)
        else:
            text += f"[{table}]\n" + "\n".join(items) + "\n"
    return Case(f"task_{i}", ["run", "t.toml", "--json"], "any", _write("t.toml", text),
                check_json, kind="task")


SWEEP_AXES = ["rho", "N", "kappa", "nu", "dt", "duration", "amplitude"]
SWEEP_TOP = ["seed", "starts", "goals", "budget", "tolerance_deg", "methods", "schemes",
             "solver", "robots", "task_start"]
SWEEP_VALUES = ["0", "1", "2", "-1", "nan", "inf", "1e9", "1000000000", '"x"', "[]",
                '["mgddf"]', '["nope"]', "true", "1e-300", "[0.5, 0.9]",
                "{ min = 0.5, max = 0.9, num = 2 }", "{ min = 0.5, max = 0.9, num = 1e6 }",
                "{ min = 0.5, max = 0.9, num = -1 }", "{ min = 1, max = 0, num = 3 }",
                "{ min = 0.1, max = 10, num = 3, log = true }", "{ num = 3 }"]


def _sweep_case(rng: random.Random, i: int) -> Case:
    head, extra = [], []
    for _ in range(rng.randint(1, 2)):
        if rng.random() < 0.5:
            head.append(f"{rng.choice(SWEEP_TOP)} = {rng.choice(SWEEP_VALUES)}")
        else:
            extra.append(f"{rng.choice(SWEEP_AXES)} = {rng.choice(SWEEP_VALUES)}")
    spec = SWEEP_SMALL.format(extra="\n".join(extra))
    keys = {h.split(" = ")[0] for h in head}
    spec = "\n".join(ln for ln in spec.splitlines() if ln.split(" = ")[0] not in keys
                     or ln.startswith("duration"))
    text = "\n".join(head) + "\n" + spec + "\n"
    # the [parameters] duration stays short unless the mutation replaced it
    flags = ["--threads", "--no-progress"]
    if rng.random() < 0.3:
        flags += [rng.choice(["--workers", "--batch"]), rng.choice(["0", "-1", "1", "2", "1000",
                                                                    "x", "1e3"])]
    return Case(f"sweep_{i}", ["sweep", "s.toml", "--out", "out", *flags], "any",
                _write("s.toml", text), kind="sweep")


OUT_TARGETS = ["/proc/x", "/nonexistent/a/b", "nodir/x", "d", "f", ".", "", "/", "x" * 300,
               "/dev/null", "ok"]


def _output_case(rng: random.Random, i: int) -> Case:
    cmd = rng.choice(["run_out", "run_html", "run_export", "sim_out", "replay_html",
                      "export_out", "sweep_out"])
    target = rng.choice(OUT_TARGETS)
    setup = _chain(_mkdir("d"), _existing_file("f"))
    suffix = {"run_out": ".npz", "sim_out": ".npz", "run_html": ".html", "replay_html": ".html",
              "run_export": ".csv", "export_out": ".csv", "sweep_out": ""}[cmd]
    if target in ("/proc/x", "nodir/x", "ok", "x" * 300):
        target = target + suffix
    if cmd.startswith("run"):
        flag = {"run_out": "--out", "run_html": "--html", "run_export": "--export"}[cmd]
        argv = [*RUN, flag, target]
    elif cmd == "sim_out":
        argv = ["sim", "--duration", "0.02", "--out", target]
    elif cmd == "replay_html":
        setup = _chain(setup, RECORD_MUTATIONS[GOOD_RECORD])
        argv = ["replay", REC, "--html", target]
    elif cmd == "export_out":
        setup = _chain(setup, RECORD_MUTATIONS[GOOD_RECORD])
        argv = ["export", REC, "--out", target]
    else:
        setup = _chain(setup, sweep_spec())
        argv = ["sweep", "s.toml", "--out", target, "--threads", "--no-progress"]
    written = target if cmd not in ("run_out", "sim_out") or target.endswith(".npz") \
        else target + ".npz"
    check = (check_record(written) if cmd in ("run_out", "sim_out")
             else check_file(written.rstrip("/") or "."))
    return Case(f"out_{i}_{cmd}", argv, "any", setup, check, kind="outputs")


def main() -> int:
    """``python tests/fuzzio.py [issue|all] [--jobs N] [--out FILE]``: run and print."""
    import argparse
    import tempfile
    from concurrent.futures import ThreadPoolExecutor
    p = argparse.ArgumentParser()
    p.add_argument("which", nargs="?", default="issue")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--only", default=None)
    args = p.parse_args()
    cases = {"issue": issue_cases, "ci": ci_cases}.get(args.which, generate)()
    if args.only:
        cases = [c for c in cases if re.search(args.only, c.name)]
    base_record()
    root = Path(tempfile.mkdtemp(prefix="fuzzio-"))
    with ThreadPoolExecutor(args.jobs) as ex:
        outs = list(ex.map(lambda c: run_case(c[1], root / f"{c[0]:04d}"), enumerate(cases)))
    for o in outs:
        print(o.line(), flush=True)
    bad = [o for o in outs if o.verdict == "bad"]
    print(f"{len(outs)} cases: {len(bad)} bad; peak RSS "
          f"{max(o.rss for o in outs) / 2**20:.0f} MiB; max {max(o.seconds for o in outs):.1f} s")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
