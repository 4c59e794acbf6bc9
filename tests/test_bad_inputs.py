"""A generated table of bad inputs through the real CLI entry point.

Each case must: exit with code 2, print exactly one line on stderr that names the key, flag or path,
print no traceback, never start a simulation, and leave no run directory that looks complete.
Cases are generated from every config leaf (its type and declared range) plus the CLI flags,
config-file tables and paths.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from config_leaves import Leaf, leaves
from harvestvs import cli
from harvestvs.batches import batch
from harvestvs.trials import closed_loop

TINY = "duration = 1.2\nsteady_from = 0.5\n[spiral]\napproach_s = 1.0\n[scene]\napples_per_tree = 1\nn_trees = 1\n"


@dataclass(frozen=True)
class Case:
    id: str
    argv: Callable[[Path], list[str]]
    """The CLI arguments, given a fresh temporary folder (which the case may fill first)."""
    names: str
    """What the error line must name (a key, a flag or a path; ``{tmp}`` is the folder)."""


def _bad_numbers(leaf: Leaf) -> list[str]:
    b = leaf.bounds
    out = ['"abc"', "true", "nan", "-inf"]
    if b is None:
        return out
    if not b.allow_inf:
        out.append("inf")
    lo = b.gt if b.gt is not None else b.ge
    hi = b.lt if b.lt is not None else b.le
    if lo is not None:
        out.append(repr(lo) if b.gt is not None else repr(lo - 1 if b.integer else lo - max(1.0, abs(lo))))
    if hi is not None and not b.allow_inf:
        out.append(repr(hi) if b.lt is not None else repr(hi + 1 if b.integer else hi * 10 if hi > 0 else hi + 1))
    if b.integer:
        out += ["1.5", "1e300"]
    else:
        out.append("1e300" if hi is not None and hi < 1e300 else "-1e300")
    return out


def _leaf_values(leaf: Leaf) -> list[str]:
    tp = leaf.type
    if typing.get_origin(tp) is typing.Literal:
        return ['"bogus"', "3", "[1]"]
    if tp is bool:
        return ["3", '"yes"', "[true]"]
    if typing.get_origin(tp) is tuple:
        n = max(1, len(leaf.default)) if isinstance(leaf.default, tuple) else 6  # an empty default: one bad entry
        args = typing.get_args(tp)
        fixed = not (len(args) == 2 and args[1] is Ellipsis)
        vals = ["5", '["a"]', "[" + ", ".join(["nan"] * n) + "]", "[" + ", ".join(["1e300"] * n) + "]"]
        if fixed or leaf.key in ("gains.K2", "gains.speed_limit", "gains.torque_limit", "scene.arm_q0"):
            vals.append("[1.0]")
        if leaf.key in ("scene.wire_heights",):
            vals.append("[-1.0]")
        return vals
    return _bad_numbers(leaf)


def _run_set(key: str, value: str) -> Callable[[Path], list[str]]:
    return lambda tmp: ["run", "--set", f"{key}={value}", "--out", str(tmp / "run"), "--quiet"]


def _file(text: str, name: str = "c.toml") -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        p = tmp / name
        p.write_text(text)
        return p

    return make


def _with_tiny(text: str) -> str:
    """The tiny run config with ``text`` added: tables after it, top-level keys before its tables."""
    return TINY + text if text.startswith("[") or not text else text + TINY


def _cases() -> list[Case]:
    cases: list[Case] = []
    for leaf in leaves():
        if leaf.key.endswith(".skew"):
            cases.append(Case(f"{leaf.key}=1.2", _run_set(leaf.key, "1.2"), leaf.key))
        for v in _leaf_values(leaf):
            cases.append(Case(f"{leaf.key}={v}", _run_set(leaf.key, v), leaf.key))
    # unknown keys in every table, and tables where values belong
    tables = sorted({leaf.key.rsplit(".", 1)[0] for leaf in leaves() if "." in leaf.key})
    for t in ["", *tables]:
        key = f"{t}.bogus" if t else "bogus"
        cases.append(Case(f"unknown {key}", _run_set(key, "1"), key))
    for t in tables:
        cases.append(Case(f"{t} as value", _run_set(t, "3"), t))
    # cross-field rules
    cases += [
        Case("steady_from >= duration", _run_set("steady_from", "25.0"), "steady_from"),
        Case(
            "rate above control rate",
            lambda tmp: [
                "run",
                "--set",
                "sensor.rate_hz=1000",
                "--set",
                "gains.dt=0.005",
                "--set",
                "scene.timestep=0.002",
                "--out",
                str(tmp / "r"),
            ],
            "rate_hz",
        ),
        Case("timestep != dt", _run_set("scene.timestep", "0.0005"), "scene.timestep"),
        Case("corner too big", _run_set("motion.corner", "0.3"), "motion.corner"),
        Case("log_every > duration", _run_set("log_every", "100000"), "log_every"),
        Case("duration 1e-9", _run_set("duration", "1e-9"), "duration"),
        Case("K1 with 3 entries", _run_set("gains.K1", "[1e-4, 1e-4, 1e-4]"), "gains.K1"),
        Case("K1 with nan entries", _run_set("gains.K1", "[" + ", ".join(["nan"] * 9) + "]"), "gains.K1"),
        Case("--set without =", lambda tmp: ["run", "--set", "gains.lam", "--out", str(tmp / "r")], "gains.lam"),
        Case("--set below a value", _run_set("seed.x", "3"), "seed"),
    ]
    # run flags
    for flag, vals in {
        "--seed": ["-1", "1.5", "x", "1e9"],
        "--duration": ["0", "nan", "inf", "-1", "1e9", "x"],
        "--video-fps": ["0", "nan", "-5", "inf", "1e9"],
        "--controller": ["pid"],
        "--motion": ["zigzag"],
        "--trajectory": ["line"],
    }.items():
        for v in vals:
            cases.append(Case(f"run {flag} {v}", lambda tmp, f=flag, v=v: ["run", f, v, "--out", str(tmp / "r")], flag))
    # scene flags and paths
    for flag, vals in {"--seed": ["-1", "x", "1e9"], "--settle": ["nan", "inf", "-1", "1e9"], "--apples-per-tree": ["-1", "1000", "1e9"]}.items():  # fmt: skip
        for v in vals:
            cases.append(Case(f"scene {flag} {v}", lambda tmp, f=flag, v=v: ["scene", f, v, "--out", str(tmp / "s")], flag))  # fmt: skip
    cases.append(Case("scene --export-xml DIR", lambda tmp: ["scene", "--out", str(tmp / "s"), "--export-xml", str(tmp)], "{tmp}"))  # fmt: skip
    cases.append(Case("scene --out file", lambda tmp: ["scene", "--out", str(_file("x", "f")(tmp))], "{tmp}/f"))
    # reproduce flags and tables
    for flag, vals in {"--seeds": ["0", "-1", "1e9", "1000000000", "1.5"], "--workers": ["-1", "1e9", "x"], "--duration": ["nan", "0"]}.items():  # fmt: skip
        for v in vals:
            cases.append(Case(f"reproduce {flag} {v}", lambda tmp, f=flag, v=v: ["reproduce", f, v, "--out", str(tmp / "rep"), "--quiet"], flag))  # fmt: skip
    for name, text, names in [
        ("[reproduce.run]", "[reproduce.run]\nseed = 1\n", "reproduce.run"),
        ("[reproduce] bogus", "[reproduce]\nbogus = 1\n", "reproduce.bogus"),
        ("[reproduce] seeds = 0", "[reproduce]\nseeds = 0\n", "reproduce.seeds"),
        ("[reproduce] seeds = 1e9", "[reproduce]\nseeds = 1000000000\n", "reproduce.seeds"),
        ("[reproduce] motions = []", "[reproduce]\nmotions = []\n", "reproduce.motions"),
        ("[reproduce] motions = [zig]", '[reproduce]\nmotions = ["zig"]\n', "reproduce.motions"),
        ("[reproduce] controllers twice", '[reproduce]\ncontrollers = ["hybrid", "hybrid"]\n', "reproduce.controllers"),
        ("[reproduce] workers = -1", "[reproduce]\nworkers = -1\n", "reproduce.workers"),
        ("reproduce = 5", "reproduce = 5\n", "'reproduce' must be a table"),
    ]:
        cases.append(Case(f"reproduce file {name}", lambda tmp, t=text: ["reproduce", str(_file(_with_tiny(t))(tmp)), "--out", str(tmp / "rep"), "--quiet"], names))  # fmt: skip
        cases.append(Case(f"run file {name}", lambda tmp, t=text: ["run", str(_file(_with_tiny(t))(tmp)), "--out", str(tmp / "r"), "--quiet"], names))  # fmt: skip
    # sweep flags and tables
    sweep_ok = TINY + "[sweep.grid]\nseed = [0, 1]\n"
    for name, extra, names in [
        ("--random 1e9", ["--random", "1000000000", "--param", "seed=0:9"], "--random"),
        ("--random 0", ["--random", "0", "--param", "seed=0:9"], "--random"),
        ("--random 1.7", ["--random", "1.7", "--param", "seed=0:9"], "--random"),
        ("--workers -1", ["--workers", "-1"], "--workers"),
        ("--grid with --random", ["--grid", "seed=0,1", "--random", "3", "--param", "seed=0:9"], "--grid"),
        ("--grid without =", ["--grid", "seed"], "--grid"),
        ("--grid empty axis", ["--grid", "seed="], "--grid"),
        ("--grid empty value", ["--grid", "seed=1,,2"], "--grid"),
        ("--grid unknown key", ["--grid", "gains.lamda=1,2"], "gains.lamda"),
        ("--grid bad value", ["--grid", "gains.lam=1,nan"], "'gains.lam' must be finite"),
        (
            "--grid 1e6 trials",
            [
                "--grid",
                "seed=" + ",".join(map(str, range(1000))),
                "--grid",
                "gains.lam=" + ",".join(str(1 + i / 1000) for i in range(1000)),
            ],
            "grid",
        ),
        ("--param 3 entries", ["--random", "3", "--param", "seed=0:1:2"], "--param"),
        ("--param lo > hi", ["--random", "3", "--param", "seed=9:0"], "seed"),
        ("--param nan", ["--random", "3", "--param", "gains.lam=nan:3"], "gains.lam"),
        ("--param without --random", ["--param", "seed=0:9"], "--param"),
        ("--random without --param", ["--random", "3"], "--param"),
        ("--backend bogus", ["--backend", "bogus"], "--backend"),
    ]:
        cases.append(Case(f"sweep {name}", lambda tmp, e=extra: ["sweep", str(_file(sweep_ok)(tmp)), "--out", str(tmp / "sw"), "--quiet", *e], names))  # fmt: skip
    for name, text, names in [
        ("random key = [1]", "[sweep]\nn = 3\n[sweep.random]\nseed = [1]\n", "seed"),
        ("random key = 5", "[sweep]\nn = 3\n[sweep.random]\nseed = 5\n", "seed"),
        ("random 3-entry range", "[sweep]\nn = 3\n[sweep.random]\nseed = [0, 1, 2]\n", "seed"),
        ("grid = 5", "[sweep]\ngrid = 5\n", "sweep.grid"),
        ("random = 5", "[sweep]\nrandom = 5\n", "sweep.random"),
        ("n = 1.7", "[sweep]\nn = 1.7\n[sweep.random]\nseed = [0, 9]\n", "n"),
        ("n = 1e9", "[sweep]\nn = 1000000000\n[sweep.random]\nseed = [0, 9]\n", "n"),
        ("no n", "[sweep.random]\nseed = [0, 9]\n", "n"),
        ("empty axis", "[sweep.grid]\nseed = []\n", "seed"),
        ("axis not a list", "[sweep.grid]\nseed = 3\n", "seed"),
        ("[sweep] bogus", "[sweep]\nbogus = 1\n[sweep.grid]\nseed = [0]\n", "bogus"),
        ("grid and random", "[sweep]\nn = 2\n[sweep.grid]\nseed = [0]\n[sweep.random]\nseed = [0, 9]\n", "grid"),
        ("seed = -1", "[sweep]\nseed = -1\nn = 2\n[sweep.random]\nseed = [0, 9]\n", "seed"),
        ("sweep = 5", "sweep = 5\n", "'sweep' must be a table"),
        ("no [sweep]", "", "[sweep]"),
    ]:
        cases.append(Case(f"sweep file {name}", lambda tmp, t=text: ["sweep", str(_file(_with_tiny(t))(tmp)), "--out", str(tmp / "sw"), "--quiet"], names))  # fmt: skip
        if name in ("[sweep] bogus", "grid = 5", "sweep = 5"):
            cases.append(Case(f"run file {name}", lambda tmp, t=text: ["run", str(_file(_with_tiny(t))(tmp)), "--out", str(tmp / "r"), "--quiet"], names))  # fmt: skip
    cases.append(Case("ray unreachable", lambda tmp: ["sweep", str(_file(sweep_ok)(tmp)), "--out", str(tmp / "sw"), "--quiet", "--backend", "ray", "--address", "127.0.0.1:9"], "--address"))  # fmt: skip
    cases.append(Case("ray address no port", lambda tmp: ["sweep", str(_file(sweep_ok)(tmp)), "--out", str(tmp / "sw"), "--quiet", "--backend", "ray", "--address", "somewhere"], "--address"))  # fmt: skip
    cases += _path_cases()
    return cases


def _path_cases() -> list[Case]:
    def run_into(make: Callable[[Path], Path]) -> Callable[[Path], list[str]]:
        return lambda tmp: ["run", str(_file(TINY)(tmp)), "--out", str(make(tmp)), "--quiet"]

    def with_entry(name: str, kind: str) -> Callable[[Path], Path]:
        def make(tmp: Path) -> Path:
            out = tmp / "r"
            out.mkdir()
            if kind == "dir":
                (out / name).mkdir()
            else:
                (out / name).write_text("x")
            return out

        return make

    def plot_with(payload: Callable[[Path], None]) -> Callable[[Path], list[str]]:
        def argv(tmp: Path) -> list[str]:
            d = tmp / "p"
            d.mkdir()
            payload(d)
            return ["plot", str(d)]

        return argv

    def npz(**arrays: np.ndarray) -> Callable[[Path], None]:
        return lambda d: np.savez(d / "trajectory.npz", **arrays)

    n = 5
    good = {"t": np.arange(n) * 0.01, "y": np.zeros((n, 9)), "y_d": np.zeros((n, 9)), "tau": np.zeros((n, 6)),
            "cond_Q": np.ones(n), "theta_norms": np.zeros((n, 3))}  # fmt: skip

    def truncated(d: Path) -> None:
        np.savez(d / "trajectory.npz", **good)
        data = (d / "trajectory.npz").read_bytes()
        (d / "trajectory.npz").write_bytes(data[: len(data) // 2])

    def good_npz_bad_config(d: Path) -> None:
        np.savez(d / "trajectory.npz", **good)
        (d / "config.json").write_text('{"run": {"controller": ')

    rng = np.random.default_rng(0)
    return [
        Case("--out is a file", run_into(lambda tmp: _file("x", "f")(tmp)), "{tmp}/f"),
        Case("--out below a file", run_into(lambda tmp: _file("x", "f")(tmp) / "sub"), "{tmp}/f"),
        Case("figures is a file", run_into(with_entry("figures", "file")), "figures"),
        Case("metrics.json is a dir", run_into(with_entry("metrics.json", "dir")), "metrics.json"),
        Case("trajectory.npz is a dir", run_into(with_entry("trajectory.npz", "dir")), "trajectory.npz"),
        Case("config.toml is a dir", run_into(with_entry("config.toml", "dir")), "config.toml"),
        Case("config file missing", lambda tmp: ["run", str(tmp / "none.toml"), "--out", str(tmp / "r")], "none.toml"),
        Case("config file is a dir", lambda tmp: ["run", str(tmp), "--out", str(tmp / "r")], "is a directory"),
        Case(
            "config not TOML", lambda tmp: ["run", str(_file("duration = = 3")(tmp)), "--out", str(tmp / "r")], "c.toml"
        ),
        Case("config binary", lambda tmp: ["run", str(_file("\x00\x01\x02")(tmp)), "--out", str(tmp / "r")], "c.toml"),
        Case("plot missing dir", lambda tmp: ["plot", str(tmp / "nothing")], "nothing"),
        Case("plot empty dir", plot_with(lambda d: None), "{tmp}/p"),
        Case("plot empty npz file", plot_with(lambda d: (d / "trajectory.npz").write_bytes(b"")), "trajectory.npz"),
        Case(
            "plot random bytes",
            plot_with(lambda d: (d / "trajectory.npz").write_bytes(rng.bytes(4096))),
            "trajectory.npz",
        ),
        Case("plot truncated npz", plot_with(truncated), "trajectory.npz"),
        Case("plot npz missing arrays", plot_with(npz(t=np.arange(3.0))), "trajectory.npz"),
        Case("plot npz wrong shape", plot_with(npz(**(good | {"y": np.zeros((n, 4))}))), "trajectory.npz"),
        Case("plot npz 2-D time", plot_with(npz(**(good | {"t": np.zeros((n, 2))}))), "trajectory.npz"),
        Case("plot npz empty", plot_with(npz(**{k: v[:0] for k, v in good.items()})), "trajectory.npz"),
        Case("plot npz strings", plot_with(npz(**(good | {"tau": np.array([["a"] * 6] * n)}))), "trajectory.npz"),
        Case("plot npz is a dir", plot_with(lambda d: (d / "trajectory.npz").mkdir()), "trajectory.npz"),
        Case("plot corrupt config.json", plot_with(good_npz_bad_config), "config.json"),
        Case("plot reproduce dir without runs", plot_with(lambda d: (d / "runs").mkdir()), "runs"),
    ]


CASES = _cases()


def test_the_table_is_large_and_covers_every_leaf():
    assert len(CASES) >= 400
    covered = {c.names for c in CASES}
    assert {leaf.key for leaf in leaves()} <= covered


@pytest.fixture
def no_simulation(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("a bad input was accepted and started a simulation")

    monkeypatch.setattr(closed_loop, "run_closed_loop", refuse)
    monkeypatch.setattr(batch, "run_closed_loop", refuse)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_gets_one_clear_line(case, tmp_path, capsys, no_simulation):
    argv = case.argv(tmp_path)
    try:
        code = cli.main(argv)
    except SystemExit as stop:  # argparse
        code = stop.code
    _, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, f"exit {code}; stderr: {err!r}"
    assert len(lines) == 1, f"expected one line, got {err!r}"
    assert "Traceback" not in err and "internal error" not in err
    must = case.names.replace("{tmp}", str(tmp_path))
    assert must in lines[0], f"the error does not name {must!r}: {lines[0]!r}"
    assert not list(tmp_path.rglob("metrics.json")) or case.id == "metrics.json is a dir"
    assert not list(tmp_path.rglob("summary.json")) and not list(tmp_path.rglob("results.csv"))


def test_numbers_in_the_table_are_really_out_of_range():
    """The generator's values are bad by construction (guards the generator itself)."""
    for leaf in leaves():
        if leaf.bounds is None or leaf.type not in (int, float):
            continue
        for v in _bad_numbers(leaf):
            try:
                x = float(v)
            except ValueError:
                continue
            assert leaf.bounds.check(int(x) if leaf.bounds.integer and math.isfinite(x) and x == int(x) and "." not in v else x) is not None, (leaf.key, v)  # fmt: skip
