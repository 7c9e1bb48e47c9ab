"""Fuzzing every user input of the command line (issue "Trust"), with hypothesis.

Inputs: TOML config files and ``--set`` values, CSV path files, MJCF files (mutations of the
contract car models/xml/car.xml), checkpoints (random bytes, truncated real ones, torch files with
the wrong content) and study folders (a tiny study whose files are corrupted or deleted, then
resumed with the same options and summarised).

The property, for every case (:func:`check_exit`): the exit code is 0 or 2; on 2 there is exactly
one line on stderr and the output folder was not touched (absent for ``run``; unchanged for a
resumed study); never a traceback, never an exception out of ``main``; and on 0 the output is
complete (``run``: config.toml, episode.npz, metrics.json, trajectory.png; a resumed study: its
config, tables, summary, report and every episode). Everything runs in this process (``main`` and
``experiments.study.summarize.main``), stderr as a separate process would print it (:func:`invoke`).

A damaged study folder is resumed (the damaged units computed again) or refused in one line;
test_a_damaged_study_folder_resumes_or_is_refused keeps one case of each damage the fuzzing found
breaking ``study`` or ``summarize`` before the store checked its files (experiments/study/store.py).

Each case is cheap: ``--duration 0.1``, K = 16, H = 8, the kinematic plant unless the case is about
MJCF. Values that are valid but would only cost time or memory (millions of samples, a 1e-300 s
control period, a 10⁹-unit residual layer) are not generated: they test the machine, not the
validation. The default suite runs :data:`EXAMPLES` ``[test][0]`` cases per test, the slow one
(``pytest -m slow``) ``[test][1]``; every test counts the cases it ran and checks the count.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import hashlib
import io
import json
import math
import os
import re
import shutil
import tempfile
import typing
import warnings
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import pytest
import tomli_w
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from experiments.cli import main
from experiments.configuration.config import Config
from mjx_vehicle.registry import Choice

REPO = Path(__file__).resolve().parents[1]
CAR_XML = REPO / "models" / "xml" / "car.xml"
OTHER_CAR_XML = REPO / "tests" / "data" / "other_car.xml"
FAST = ("--duration", "0.1", "--set", "mppi.num_samples=16", "--set", "mppi.horizon=8")
RUN_FILES = ["config.toml", "episode.npz", "metrics.json", "trajectory.png"]

EXAMPLES = {  # test → (default suite, slow suite) hypothesis examples
    "set": (190, 1500),
    "config": (100, 800),
    "csv": (100, 800),
    "mjcf": (75, 600),
    "checkpoint": (75, 600),
    "study": (20, 150),
}
SIZES = ["default", pytest.param("slow", marks=[pytest.mark.slow, pytest.mark.timeout(3000)])]
CASES: Counter = Counter()
"""Cases executed, per test and size (what the module reports and checks)."""
EXITS: Counter = Counter()
"""Exit codes seen, per test and size: the share of cases that get past validation."""


def fuzz_settings(test: str, size: str):
    n = EXAMPLES[test][0 if size == "default" else 1]
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        print_blob=False,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


def report_count(test: str, size: str) -> None:
    n = CASES[test, size]
    exits = ", ".join(f"exit {c}: {k}" for (t, s, c), k in sorted(EXITS.items(), key=str) if (t, s) == (test, size))
    print(f"\nfuzz {test}[{size}]: {n} cases ({exits})")
    assert n >= EXAMPLES[test][0 if size == "default" else 1], n


@pytest.fixture(autouse=True)
def _no_debug_tracebacks(monkeypatch):
    monkeypatch.delenv("MJX_VEHICLE_DEBUG", raising=False)  # it turns failures into tracebacks


# ----------------------------------------------------------------------------- running the CLI


@contextlib.contextmanager
def _fd_output(fd: int):
    """What is written to file descriptor ``fd`` (C code such as MuJoCo's parser writes there,
    past ``sys.stderr``) while the block runs; read the yielded list after the block."""
    libc = ctypes.CDLL(None)
    saved = os.dup(fd)
    text: list[str] = []
    with tempfile.TemporaryFile() as f:
        os.dup2(f.fileno(), fd)
        try:
            yield text
        finally:
            libc.fflush(None)
            os.dup2(saved, fd)
            os.close(saved)
            f.seek(0)
            text.append(f.read().decode(errors="replace"))


def invoke(argv: list[str], entry=main) -> tuple[int, str, str]:
    """``entry(argv)`` in this process: (exit code, stdout, stderr), as a separate process would
    print them: what C code writes to the file descriptors and the Python warnings shown (by
    default filters, which hide deprecations) included. An exception out of ``entry`` fails."""
    out, err = io.StringIO(), io.StringIO()
    threads = torch.get_num_threads()
    try:
        with (
            _fd_output(1) as c_out,
            _fd_output(2) as c_err,
            warnings.catch_warnings(record=True) as shown,
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
        ):
            warnings.simplefilter("default")
            warnings.filterwarnings("ignore", category=DeprecationWarning)
            warnings.filterwarnings("ignore", category=PendingDeprecationWarning)
            code = entry([str(a) for a in argv])
    except Exception as exc:
        raise AssertionError(f"exception out of the command line for {argv!r}: {exc!r}") from exc
    finally:
        torch.set_num_threads(threads)  # `run` sets the config's threads for this process
    shown_text = "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno, "") for w in shown)
    return code, c_out[0] + out.getvalue(), c_err[0] + shown_text + err.getvalue()


def lines(text: str) -> list[str]:
    """The lines a terminal or a line-oriented reader sees (str.splitlines also splits at \\x1c–\\x1e,
    \\x85 and U+2028, which neither does)."""
    return re.split(r"\r\n|\r|\n", text.removesuffix("\n"))


def check_exit(argv, code: int, stdout: str, stderr: str) -> None:
    """Exit 0 or 2; on 2 one line on stderr; never a traceback."""
    assert code in (0, 2), f"exit {code} for {argv!r}: {stderr.strip()[-600:]}"
    assert "Traceback" not in stderr and "Traceback" not in stdout, (argv, stderr[-600:])
    if code == 2:
        assert stderr.endswith("\n") and len(lines(stderr)) == 1, f"not one line on stderr for {argv!r}: {stderr!r}"


def check_run_on_file(tally: tuple[str, str], name: str, data: bytes, args) -> int:
    """:func:`check_run` with ``data`` written to a file ``name`` in a fresh directory; ``args(file)``
    gives the arguments."""
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / name
        f.write_bytes(data)
        return check_run(tally, args(f), Path(tmp) / "run")


def check_run(tally: tuple[str, str], args, out: Path) -> int:
    """``mjx-vehicle run ARGS --out OUT``, and the property (``out`` must not exist before);
    ``tally``: (test, size) whose exit codes it counts."""
    argv = ["run", *args, "--out", out]
    with contextlib.chdir(out.parent):  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
        code, stdout, stderr = invoke(argv)
    EXITS[(*tally, code)] += 1
    check_exit(argv, code, stdout, stderr)
    if code == 2:
        assert not out.exists(), f"exit 2 left {out} behind for {argv!r}"
    else:
        assert sorted(p.name for p in out.iterdir()) == RUN_FILES, argv
    assert not [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.tmp")], argv
    return code


# ----------------------------------------------------------------------------- the config schema


def _schema(cls, prefix: tuple = ()) -> list[tuple[tuple[str, ...], object]]:
    """Every config key as (path, annotation), the options of every registry entry of a choice
    section included (each is a key of that section, valid only beside its entry's name)."""
    keys = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint) and issubclass(hint, Choice):
            keys.append(((*prefix, f.name, hint.selector), str))
            for name in hint.registry.names():
                options = hint.registry.entry(name).options
                if options is not None:
                    keys += _schema(options, (*prefix, f.name))
        elif dataclasses.is_dataclass(hint):
            keys += _schema(hint, (*prefix, f.name))
        else:
            keys.append(((*prefix, f.name), hint))
    return sorted(set(keys), key=lambda k: k[0])


SCHEMA = _schema(Config)
SECTIONS = sorted({k[0] for k, _ in SCHEMA if len(k) > 1})


def _names(registry_path: str) -> list[str]:
    module, name = registry_path.rsplit(".", 1)
    return list(getattr(__import__(module, fromlist=[name]), name).names())


CHECKPOINT_PLACEHOLDER = "@checkpoint@"  # replaced by a real checkpoint's path where one exists
STRINGS = {  # interesting strings per key (besides random text)
    "plant.name": [*_names("mjx_vehicle.plants.PLANTS"), "Kinematic", "hovercraft", ""],
    "path.name": [*_names("mjx_vehicle.paths.PATHS"), "circle", ""],
    "controller.name": [*_names("controllers.registry.CONTROLLERS"), "pid", ""],
    "residual.kind": [*_names("controllers.residuals.RESIDUALS"), "gp", ""],
    "disturbance.mode": ["velocity", "road", "force", "gust"],
    "mppi.device": ["cpu", "cuda", "cuda:0", "cpu:0", "meta", "mps", "tpu", "", "cpu:x"],
    "mppi.dtype": ["float32", "float64", "float16", "int64"],
    "plant.tyres": ["contact", "magic-formula", "pacejka"],
    "plant.drive": ["differential", "locked", "awd"],
    "plant.xml": ["", "missing.xml", "no\nsuch.xml", str(REPO / "README.md"), str(REPO), str(OTHER_CAR_XML)],
    "path.file": [
        "",
        "missing.csv",
        "no\nsuch.csv",
        str(REPO / "README.md"),
        str(REPO),
        str(REPO / "experiments/paths/lane_change.csv"),
    ],
    "controller.model": ["", "missing.pt", "no\nsuch.pt", str(REPO / "README.md"), str(REPO), CHECKPOINT_PLACEHOLDER],
    "controller.hold": ["step", "stage", "never"],
    "residual.activation": ["softplus", "tanh", "relu", "elu", "silu", "sigmoid"],
    "residual.features": ["xy", "heading", "speed", "steer", "time", "yaw"],
    "training.split": ["episode", "transition", "random"],
    "study.plants": [*_names("mjx_vehicle.plants.PLANTS"), "hovercraft"],
    "study.paths": [*_names("mjx_vehicle.paths.PATHS"), "circle"],
    "study.controllers": [*_names("controllers.registry.CONTROLLERS"), "pid"],
    "study.residuals": [*_names("controllers.residuals.RESIDUALS"), "gp"],
    "study.reduced": [*_names("controllers.registry.CONTROLLERS"), "pid"],
    "study.csv_paths": ["paths/lane_change.csv", "missing.csv"],
    "study.variants": ["mujoco-car:plant.friction=0.65", "kinematic:plant.drag=0.1", "nope:x=1", "x", "a:b"],
}
OUT_OF_RANGE_INTS = [2**63, -(2**63) - 1, 2**64, 10**30]
"""Integers past int64 (TOML's range): to be refused, never a resource."""
BIG_INTS = [2**31, 2**63 - 1]
"""Integers past C int: valid 64-bit values, generated only for the keys not in SMALL_INT_KEYS."""
SMALL_INT_KEYS = {  # keys whose large valid values only cost time or memory: small values here
    "mppi.num_samples": (-2, 24),
    "mppi.horizon": (-2, 12),
    "threads": (-2, 3),
    "controller.samples": (-2, 8),
    "controller.threads": (-1, 2),
    "residual.hidden": (-2, 8),
    "guard.window": (-2, 30),
    "render.width": (-2, 64),
    "render.height": (-2, 64),
    "render.fps": (-2, 30),
}
SPECIAL_FLOATS = [0.0, -0.0, -1.0, 1.0, 0.5, 2.0, math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, 5e-324]
DT_FLOATS = [0.05, 0.025, 0.1, 0.3, 1.0, 1e9, 1e300, 0.0, -0.05, math.nan, math.inf, -math.inf]
"""``vehicle.dt``: a tiny positive period means duration/dt steps; none below 0.025 s here."""


def _elements(key: str, hint) -> st.SearchStrategy:
    """Values of the annotation's type for ``key`` (mostly in range, some not)."""
    if hint is bool:
        return st.booleans()
    if hint is int:
        lo, hi = SMALL_INT_KEYS.get(key, (-5, 60))
        big = [0, -1, *OUT_OF_RANGE_INTS, *([] if key in SMALL_INT_KEYS else BIG_INTS)]
        return st.one_of(st.integers(max(lo, 1), hi), st.integers(lo, hi), st.sampled_from(big))
    if hint is float:
        if key == "vehicle.dt":
            return st.sampled_from(DT_FLOATS)
        special = st.sampled_from(SPECIAL_FLOATS)
        return st.one_of(st.floats(0.01, 10), special, special, st.floats(-20, 20), st.integers(-3, 5))
    if hint is str:
        pool = st.sampled_from(STRINGS.get(key, ["", "x"]))
        return st.one_of(pool, pool, st.text(max_size=12))
    return any_value()


def typed_value(key: str, hint) -> st.SearchStrategy:
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        element = _elements(key, args[0])
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(element, max_size=4)
        return st.one_of(
            st.tuples(*(_elements(key, a) for a in args)).map(list), st.lists(element, max_size=len(args) + 1)
        )
    return _elements(key, hint)


def any_value() -> st.SearchStrategy:
    """A TOML value of any type (a wrong type for most keys)."""
    scalar = st.one_of(
        st.booleans(),
        st.integers(-5, 60),
        st.sampled_from(OUT_OF_RANGE_INTS),
        st.sampled_from(SPECIAL_FLOATS),
        st.text(max_size=8),
    )
    return st.recursive(
        scalar,
        lambda inner: st.one_of(
            st.lists(inner, max_size=3), st.dictionaries(st.sampled_from(["a", "name", "x", ""]), inner, max_size=2)
        ),
        max_leaves=4,
    )


def file_name(suffix: str) -> st.SearchStrategy:
    """A file name (mostly plain; with a space, a line break, non-ASCII letters, no suffix)."""
    plain = st.just(f"input{suffix}")
    odd = st.sampled_from([f"with space{suffix}", f"line\nbreak{suffix}", f"ünï-çødé{suffix}", "input", f"-{suffix}"])
    return st.one_of(plain, plain, plain, odd)


KEY_TEXT = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=10)


@st.composite
def setting(draw) -> tuple[tuple[str, ...], object]:
    """(key path, value): a schema key with a value of its type or of any type, or an odd key."""
    path, hint = draw(st.sampled_from(SCHEMA))
    key = ".".join(path)
    choice = draw(st.integers(0, 9))
    if choice < 7:
        return path, draw(typed_value(key, hint))
    if choice < 9:
        return path, draw(any_value())
    odd = draw(
        st.one_of(
            st.sampled_from(
                [(path[0],), (*path, "x"), (path[0], path[-1].upper()), ("nosection", path[-1]), (path[0], "a\nb")]
            ),
            st.lists(KEY_TEXT, min_size=1, max_size=3).map(tuple),
        )
    )
    return odd, draw(any_value())


def toml_literal(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_literal(v)}" for k, v in value.items()) + "}"


# ----------------------------------------------------------------------------- a real checkpoint


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict[str, Path]:
    """A real checkpoint per residual kind, tiny ([4] hidden units), untrained."""
    from controllers.checkpoint import save_checkpoint
    from controllers.residuals import RESIDUALS, make_residual
    from mjx_vehicle.conventions import VehicleParams

    folder = tmp_path_factory.mktemp("checkpoints")
    files = {}
    for kind in RESIDUALS.names():
        files[kind] = folder / f"{kind}.pt"
        residual = make_residual(kind, RESIDUALS.get(kind).Options(hidden=(4,)))
        save_checkpoint(files[kind], residual, VehicleParams(), "kinematic", {})
    return files


# ----------------------------------------------------------------------------- --set and --config


@pytest.mark.parametrize("size", SIZES)
def test_fuzz_set_values(size, checkpoints):
    """``--set section.key=value``: schema keys with values of their type or any type, odd keys, raw text."""
    raw = st.one_of(
        st.text(max_size=20),
        st.builds(lambda k, v: f"{k}={v}", st.sampled_from([".".join(k) for k, _ in SCHEMA]), st.text(max_size=12)),
    )
    structured = setting().map(lambda kv: ".".join(kv[0]) + "=" + toml_literal(kv[1]))
    arguments = st.lists(st.one_of(structured, structured, structured, raw), min_size=1, max_size=2)

    @fuzz_settings("set", size)
    @given(arguments, st.booleans())
    @example(["mppi.device=xyz"], False)  # the bugs this fuzzing found, fixed (exit 1 or two lines before)
    @example(["mppi.device=meta"], False)
    @example(["mppi.device=cuda:7"], True)
    @example(["disturbance.omega=[inf, 0.5, 0.5]"], False)
    @example(["disturbance.phase=[0, nan, 0]"], False)
    @example(["seed=99999999999999999999"], False)
    @example(["threads=2147483648"], False)
    @example(["cost.position=1" + "0" * 400], False)
    @example(["a\nb=1"], False)
    @example(['path.file="no\\nsuch.csv"'], True)
    def case(texts, equals_form):
        CASES["set", size] += 1
        texts = [t.replace(CHECKPOINT_PLACEHOLDER, str(checkpoints["icode"])) for t in texts]
        args = [a for t in texts for a in ([f"--set={t}"] if equals_form else ["--set", t])]
        with tempfile.TemporaryDirectory() as tmp:
            check_run(("set", size), [*FAST, *args], Path(tmp) / "run")

    case()
    report_count("set", size)


def _document(draw) -> dict:
    data: dict = {}
    for path, value in draw(st.lists(setting(), max_size=6)):
        node = data
        for part in path[:-1]:
            child = node.get(part)
            if not isinstance(child, dict):
                child = node[part] = {}
            node = child
        node[path[-1]] = value
    if draw(st.integers(0, 9)) == 0:  # a section that is not a table
        data[draw(st.sampled_from(SECTIONS))] = draw(any_value())
    return data


@st.composite
def config_file(draw) -> bytes:
    """A TOML config: schema keys and odd ones, then maybe mangled (truncated, garbled, not UTF-8)."""
    text = tomli_w.dumps(_document(draw)).encode()
    mangle = draw(st.integers(0, 9))
    if mangle == 0:
        text = text[: draw(st.integers(0, len(text)))]
    elif mangle == 1:
        at = draw(st.integers(0, len(text)))
        text = (
            text[:at] + draw(st.sampled_from([b"[", b"]", b"=", b'"', b"\n[mppi]\n", b"\xff\xfe", b"\x00"])) + text[at:]
        )
    elif mangle == 2:
        text = draw(st.binary(max_size=200))
    elif mangle == 3:
        text = b"\xef\xbb\xbf" + text  # a UTF-8 byte-order mark
    return text


@pytest.mark.parametrize("size", SIZES)
def test_fuzz_config_files(size, checkpoints):
    """``--config FILE`` (one or two files): generated TOML, some of it mangled."""

    @fuzz_settings("config", size)
    @given(st.lists(st.tuples(config_file(), file_name(".toml")), min_size=1, max_size=2))
    @example([(b"[disturbance]\nomega = [inf, 0.5, 0.5]\n", "input.toml")])  # found: exit 1 before
    @example([(b'"a\\nb" = 1\n', "input.toml")])  # found: two lines on stderr before
    @example([(b"seed = 99999999999999999999\n", "line\nbreak.toml")])
    def case(files):
        CASES["config", size] += 1
        with tempfile.TemporaryDirectory() as tmp:
            args = []
            for i, (data, name) in enumerate(files):
                f = Path(tmp) / f"{i}{name}"
                f.write_bytes(data.replace(CHECKPOINT_PLACEHOLDER.encode(), str(checkpoints["icode"]).encode()))
                args += ["--config", f]
            check_run(("config", size), [*args, *FAST], Path(tmp) / "run")  # FAST after: --set beats the files

    case()
    report_count("config", size)


# ----------------------------------------------------------------------------- CSV paths


CSV_NUMBER = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False).map(repr),
    st.integers(-100, 100).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e308", "-1e308", "1e-308", "", " ", "abc", "0x10", "1,5", "1_0", "∞"]),
)
CSV_HEADERS = [
    "t,x,y",
    " t , x , y ",
    "x,y,t",
    "t,x,y,v",
    "v,t,x,y",
    "T,X,Y",
    "t,x",
    "t;x;y",
    "t,x,y,",
    "t,t,x,y",
    "",
    "time,x,y",
]


@st.composite
def csv_file(draw) -> bytes:
    """A CSV path: headers right and wrong, rows of increasing, equal or shuffled times, odd cells."""
    if draw(st.integers(0, 19)) == 0:
        return draw(st.binary(max_size=200))
    if draw(st.integers(0, 2)):  # a well-formed path (mostly): increasing t, finite x, y
        header = draw(st.sampled_from(["t,x,y", "t,x,y", " t , x , y ", "x,y,t", "t,x,y,v", "v,t,x,y", "t,x,y,"]))
        names = [h.strip() for h in header.split(",")]
        n = draw(st.integers(4, 10) if draw(st.integers(0, 5)) else st.integers(0, 3))
        steps = draw(st.lists(st.floats(0.05, 5), min_size=n, max_size=n))
        if n and draw(st.integers(0, 3)) == 0:  # one odd step: tiny, huge, zero, backwards
            steps[draw(st.integers(0, n - 1))] = draw(st.sampled_from([1e-9, 1e-300, 1e6, 0.0, -1.0]))
        t0 = draw(st.sampled_from([0.0, 0.0, -5.0, 1e9, 3.5]))
        times = [t0 + sum(steps[:i]) for i in range(n)]
        scale = draw(st.sampled_from([1.0, 1.0, 10.0, 1e-6, 1e6]))
        coords = st.lists(st.floats(-20, 20).map(lambda v: v * scale), min_size=n, max_size=n)
        values = {"t": times, "x": draw(coords), "y": draw(coords)}
        rows = [[repr(values[c][i]) if c in values else "0" for c in names] for i in range(n)]
    else:
        header = draw(st.one_of(st.sampled_from(CSV_HEADERS), st.text(max_size=10)))
        columns = draw(st.integers(2, 4))
        rows = draw(st.lists(st.lists(CSV_NUMBER, min_size=columns, max_size=columns), max_size=12))
    lines = [header] + [",".join(r) for r in rows]
    if draw(st.integers(0, 3)) == 0 and len(lines) > 1:
        lines.insert(draw(st.integers(1, len(lines))), draw(st.sampled_from(["", "  ", "# comment", ",,", "1,2"])))
    eol = draw(st.sampled_from(["\n", "\n", "\r\n", "\r"]))
    text = eol.join(lines) + draw(st.sampled_from([eol, ""]))
    return (("\ufeff" if draw(st.integers(0, 9)) == 0 else "") + text).encode()  # a UTF-8 byte-order mark


ILL_POSED_CSV = b"t,x,y\n0,0,0\n1,1,1\n1.000000001,2,1\n1.000000002,3,1\n2,4,0\n"
"""Times 1e-9 s apart: no smoothing spline (found by this fuzzing)."""


@pytest.mark.parametrize("size", SIZES)
def test_fuzz_csv_paths(size):
    """``--path-file CSV``: generated paths, good and bad; and ``path.speed_scale`` with them."""

    @fuzz_settings("csv", size)
    @given(csv_file(), file_name(".csv"), st.sampled_from([1.0, 1.0, 1.0, 3.0, 1e-3, 1e6]))
    @example(ILL_POSED_CSV, "input.csv", 1.0)  # found: exit 1 (scipy: "the problem is ill-posed") before
    def case(data, name, speed_scale):
        CASES["csv", size] += 1
        check_run_on_file(
            ("csv", size), name, data, lambda f: [*FAST, "--set", f"path.speed_scale={speed_scale}", "--path-file", f]
        )

    case()
    report_count("csv", size)


# ----------------------------------------------------------------------------- MJCF files


def _xml_tree(file: Path) -> ET.Element:
    return ET.fromstring(file.read_text())


XML_VALUES = ["0", "-1", "1e9", "-1e9", "nan", "inf", "-inf", "", "abc", "0.5", "2", "0.01", "1 2 3", "0 0 0 0", "true"]
SIZE_ATTRS = {"width", "height", "offwidth", "offheight"}  # image sizes: a huge one allocates at compile
XML_TAGS = ["position", "velocity", "motor", "general", "body", "geom", "joint", "site", "numeric", "inertial",
            "freejoint", "camera", "frame", "text"]  # fmt: skip
XML_NAMES = ["chassis", "rear_axle", "steer_left", "steer", "Steer_left", "drive", "drive_x", "wheelbase",
             "wheel_radius", "root", "motor_left", "", "rear_left_spin", "chase", "top"]  # fmt: skip


@st.composite
def mjcf_file(draw) -> bytes:
    """A contract car (car.xml, or tests/data/other_car.xml) with 1–3 mutations: an element deleted,
    duplicated, renamed or turned into another element, an attribute changed or removed; then maybe
    truncated or garbled."""
    root = _xml_tree(draw(st.sampled_from([CAR_XML, CAR_XML, CAR_XML, OTHER_CAR_XML])))
    for _ in range(draw(st.sampled_from([1, 1, 2, 3]))):
        elements = list(root.iter())
        parents = {child: parent for parent in elements for child in parent}
        el = elements[draw(st.integers(0, len(elements) - 1))]
        op = draw(
            st.sampled_from(["attribute", "attribute", "drop-attribute", "delete", "duplicate", "rename", "retag"])
        )
        if op in ("delete", "duplicate") and el in parents:
            parent = parents[el]
            if op == "delete":
                parent.remove(el)
            else:
                parent.insert(list(parent).index(el), ET.fromstring(ET.tostring(el)))
        elif op == "rename":
            el.set("name", draw(st.one_of(st.sampled_from(XML_NAMES), st.text("abcdrstv_*", max_size=8))))
        elif op == "retag" and el in parents:  # another element: a velocity servo for a position one, …
            el.tag = draw(st.sampled_from(XML_TAGS))
        elif el.attrib:
            attr = draw(st.sampled_from(sorted(el.attrib)))
            if op == "drop-attribute":
                del el.attrib[attr]
            else:
                value = draw(st.sampled_from(XML_VALUES))
                if attr in SIZE_ATTRS and value in ("1e9", "inf"):
                    value = "2"
                el.set(attr, value)
    text = ET.tostring(root, encoding="unicode").encode()
    mangle = draw(st.integers(0, 11))
    if mangle == 0:
        text = text[: draw(st.integers(0, len(text)))]
    elif mangle == 1:
        at = draw(st.integers(0, len(text)))
        text = text[:at] + draw(st.sampled_from([b"<", b">", b'"', b"</body>", b"<body>", b"&", b"\xff"])) + text[at:]
    return text


PLANT_VARIANTS = [
    (),
    ("--set", "plant.tyres=contact", "--set", "disturbance.mode=velocity"),
    ("--set", "plant.wheelbase=3.0", "--set", "plant.steer_kp=20000", "--set", "plant.mass_scale=1.5"),
    ("--set", "plant.friction=0.9", "--set", "disturbance.enabled=false"),
    ("--controller", "mujoco-mppi", "--set", "controller.samples=4"),
]


@pytest.mark.parametrize("size", SIZES)
def test_fuzz_mjcf_files(size):
    """``--plant mujoco-car --plant-xml FILE``: mutations of the contract cars."""

    car = CAR_XML.read_bytes()

    @fuzz_settings("mjcf", size)
    @given(mjcf_file(), file_name(".xml"), st.sampled_from(PLANT_VARIANTS))
    # found: MuJoCo's compiler errors were exit 1 (two lines), its NaN warning a second line before exit 2
    @example(car.replace(b'size="0.33 0.11"', b'size="0 0.11"'), "input.xml", ())
    @example(car.replace(b'<material name="hub"', b'<material name="hubcap"'), "input.xml", ())
    @example(car.replace(b'data="2.5"', b'data="nan"'), "input.xml", ())
    @example(car.replace(b'mass="1200"', b'mass="nan"'), "input.xml", ())
    def case(data, name, variant):
        CASES["mjcf", size] += 1
        check_run_on_file(
            ("mjcf", size), name, data, lambda f: [*FAST, "--plant", "mujoco-car", "--plant-xml", f, *variant]
        )

    case()
    report_count("mjcf", size)


# ----------------------------------------------------------------------------- checkpoints


JSON_VALUES = [None, True, False, -1, 0, 1, 2, 4, 0.5, 1e300, math.nan, 10**400, "", "abc", "icode", [], [4], [-1],
               [0], [4, 4], [2**63], [True], ["a"], [4.5], {}, {"a": 1}]  # fmt: skip
HEADER_KEYS = ["format", "kind", "hidden", "activation", "features", "clip", "shared", "plant", "dt", "wheelbase",
               "code_version", "extra"]  # fmt: skip


class Checkpoints(dict):
    """Residual kind → the bytes of a real checkpoint (shown by name in hypothesis's reports)."""

    def __repr__(self) -> str:
        return f"<checkpoints of {', '.join(self)}>"


@st.composite
def checkpoint_file(draw, real: Checkpoints) -> tuple[str, bytes]:
    """(the residual kind it claims, its bytes): random bytes, a real checkpoint truncated or with
    bytes flipped, or a torch file whose header or state dict is wrong."""
    kind = draw(st.sampled_from(sorted(real)))
    data = real[kind]
    op = draw(st.sampled_from(["random", "truncate", "flip", "content", "content", "content"]))
    if op == "random":
        return kind, draw(st.binary(max_size=600))
    if op == "truncate":
        return kind, data[: draw(st.integers(0, len(data) - 1))]
    if op == "flip":
        data = bytearray(data)
        for at in draw(st.lists(st.integers(0, len(data) - 1), min_size=1, max_size=4)):
            data[at] ^= draw(st.integers(1, 255))
        return kind, bytes(data)
    blob = torch.load(io.BytesIO(data), weights_only=True)
    header, state = json.loads(blob["header"]), dict(blob["state_dict"])
    for _ in range(draw(st.integers(1, 3))):
        if draw(st.integers(0, 2)):  # the header: a key dropped or set to another value
            key = draw(st.sampled_from(HEADER_KEYS))
            if draw(st.integers(0, 3)) == 0:
                header.pop(key, None)
            else:
                header[key] = draw(st.sampled_from([*JSON_VALUES, *_names("controllers.residuals.RESIDUALS")]))
        elif tensors := sorted(k for k, v in state.items() if isinstance(v, torch.Tensor)):
            # the state dict: a tensor dropped, reshaped, NaN, integer, not a tensor; an extra one
            name = draw(st.sampled_from(tensors))
            change = draw(st.sampled_from(["drop", "shape", "nan", "dtype", "scalar", "extra"]))
            if change == "drop":
                del state[name]
            elif change == "shape":
                state[name] = torch.zeros(*[s + 1 for s in state[name].shape], 1)
            elif change == "nan":
                state[name] = torch.full(state[name].shape, math.nan)
            elif change == "dtype":
                state[name] = state[name].to(torch.int64)
            elif change == "scalar":
                state[name] = draw(st.sampled_from([1, "x", None, [1.0]]))
            else:
                state["extra.weight"] = torch.ones(2)
    text = json.dumps(header)
    whole = {"header": text, "state_dict": state}
    shape = draw(
        st.sampled_from(["ours", "ours", "ours", "header-text", "header-list", "state-list", "list", "no-state"])
    )
    if shape == "header-text":
        whole["header"] = draw(st.sampled_from(["{not json", "", "[1, 2]", "null", '"x"', "NaN"]))
    elif shape == "header-list":
        whole["header"] = [1, 2]
    elif shape == "state-list":
        whole["state_dict"] = [1, 2]
    elif shape == "list":
        whole = [text, state]
    elif shape == "no-state":
        del whole["state_dict"]
    out = io.BytesIO()
    torch.save(whole, out)
    return kind, out.getvalue()


@pytest.mark.parametrize("size", SIZES)
def test_fuzz_checkpoints(size, checkpoints):
    """``--controller KIND-mppi --model FILE``: corrupt, truncated and wrong checkpoints."""
    real = Checkpoints({kind: f.read_bytes() for kind, f in checkpoints.items()})

    def with_header(**changes) -> tuple[str, bytes]:
        blob = torch.load(io.BytesIO(real["icode"]), weights_only=True)
        out = io.BytesIO()
        torch.save(
            {"header": json.dumps({**json.loads(blob["header"]), **changes}), "state_dict": blob["state_dict"]}, out
        )
        return "icode", out.getvalue()

    @fuzz_settings("checkpoint", size)
    @given(checkpoint_file(real), file_name(".pt"), st.sampled_from(["mppi", "dob-mppi"]), st.integers(0, 5))
    @example(("icode", real["icode"]), "input.pt", "mppi", 1)  # the real one: exit 0
    @example(with_header(dt="abc"), "input.pt", "mppi", 1)  # found: exit 1 (float() of the header) before
    @example(with_header(wheelbase=[2.5]), "input.pt", "mppi", 1)
    @example(with_header(clip=10**400), "input.pt", "mppi", 1)  # found: OverflowError, exit 1 before
    # found: pickle protocol 3 in the header: torch's UserWarning was a second line before exit 2
    @example(("icode", real["icode"].replace(b"\x80\x02}q\x00", b"\x80\x03}q\x00", 1)), "input.pt", "mppi", 0)
    def case(claimed, name, family, other):
        CASES["checkpoint", size] += 1
        kind, data = claimed
        if other == 0:  # the controller of another kind than the checkpoint's
            kind = sorted(real)[(sorted(real).index(kind) + 1) % len(real)]
        check_run_on_file(
            ("checkpoint", size), name, data, lambda f: [*FAST, "--controller", f"{kind}-{family}", "--model", f]
        )

    case()
    report_count("checkpoint", size)


# ----------------------------------------------------------------------------- study folders


STUDY = (
    "--duration", "0.1", "--set", "mppi.num_samples=16", "--set", "mppi.horizon=8",
    "--set", "residual.hidden=[4]", "--set", "training.epochs=1", "--set", "collection.rounds=0",
    "--set", "collection.rand_episodes=1", "--set", "collection.rand_duration=0.5",
    "--set", "study.plants=['kinematic']", "--set", "study.paths=['sine']",
    "--set", "study.controllers=['mppi','icode-mppi']", "--set", "study.residuals=['icode']",
    "--set", "study.seeds=[0]", "--set", "study.paper_seeds=[]", "--set", "study.csv_paths=[]",
    "--set", "study.variants=[]", "--set", "study.videos=false", "--set", "study.training_seeds=[0]",
)  # fmt: skip
STUDY_FILES = ["config.toml", "configs/kinematic.toml", "summary.json", "report.html", "tables/table2.md"]


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory) -> Path:
    """A finished tiny study: one plant, one path, one seed, mppi and a 4-unit ICODE model."""
    out = tmp_path_factory.mktemp("study") / "study"
    code, _, err = invoke(["study", *STUDY, "--out", out])
    assert code == 0, err
    return out


def _snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        for p in sorted(root.rglob("*"))
    }


@st.composite
def study_damage(draw, entries: list[str]) -> list[tuple]:
    """1–2 edits of a study folder: a file or folder deleted, emptied, truncated, replaced by random
    bytes or by other JSON, a folder replaced by a file, a stray file added."""
    edits = []
    for _ in range(draw(st.integers(1, 2))):
        entry = draw(st.sampled_from(entries))
        op = draw(st.sampled_from(["delete", "empty", "truncate", "random", "json", "stray"]))
        if op == "truncate":
            edits.append((op, entry, draw(st.floats(0, 1))))
        elif op == "random":
            edits.append((op, entry, draw(st.binary(min_size=1, max_size=100))))
        elif op == "json":
            edits.append(
                (op, entry, json.dumps(draw(st.sampled_from([{}, [], None, 1, {"error": 1}, {"rmse_x": "a"}]))))
            )
        elif op == "stray":
            folder = draw(st.sampled_from(["episodes", "models", "tables", "configs", "."]))
            name = draw(st.sampled_from(["kinematic_sine_mppi_s0.error.json", "x.json", "x.npz", "extra.toml", "x"]))
            edits.append((op, f"{folder}/{name}", draw(st.sampled_from([b"", b"{}", b'{"error": "boom"}', b"\x00"]))))
        else:
            edits.append((op, entry, None))
    return edits


def _damage(root: Path, edits) -> None:
    for op, entry, arg in edits:
        p = root / entry
        if op == "stray":
            if any(q.exists() and not q.is_dir() for q in p.parents if root in q.parents):
                continue  # an earlier edit made its folder a file: nothing to put there
            p.parent.mkdir(parents=True, exist_ok=True)
            if not p.is_dir():
                p.write_bytes(arg)
            continue
        if not p.exists():
            continue
        if op == "delete":
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        elif p.is_dir():  # a folder becomes a file
            shutil.rmtree(p)
            p.write_bytes(b"" if op != "random" else arg)
        elif op == "empty":
            p.write_bytes(b"")
        elif op == "truncate":
            data = p.read_bytes()
            p.write_bytes(data[: int(len(data) * arg)])
        elif op == "random":
            p.write_bytes(arg)
        else:
            p.write_text(arg)


def check_study(study: Path, out: Path, edits, tally: tuple[str, str] = ("", "")) -> int:
    """``study`` resumed on ``out`` (a damaged copy of ``study``) with its own options, then
    ``summarize``: the property; returns the study's exit code."""
    before = _snapshot(out)
    argv = ["study", *STUDY, "--out", out]
    code, stdout, stderr = invoke(argv)
    EXITS[(*tally, code)] += 1
    check_exit([*argv, edits], code, stdout, stderr)
    if code == 2:
        assert _snapshot(out) == before, f"exit 2 changed the study folder after {edits}"
    else:
        assert all((out / f).is_file() for f in STUDY_FILES), edits
        for episode in sorted((study / "episodes").glob("*.json")):  # every episode done or failed
            name = episode.stem
            done = (out / "episodes" / f"{name}.json").is_file() and (out / "episodes" / f"{name}.npz").is_file()
            assert done or (out / "episodes" / f"{name}.error.json").is_file(), (name, edits)
        assert not list(out.rglob(".*tmp*")), edits
    summary_code, _, stderr = invoke(["summarize", out])
    assert summary_code in (0, 2) and "Traceback" not in stderr, (edits, summary_code, stderr)
    if summary_code == 2:
        assert len(lines(stderr)) == 1, (edits, stderr)
    return code


@pytest.mark.parametrize("size", SIZES)
def test_fuzz_study_folders(size, tiny_study):
    """A tiny study's folder damaged, then ``study`` resumed with the same options and
    ``mjx-vehicle summarize DIR``: the property for every damage."""
    entries = sorted(str(p.relative_to(tiny_study)) for p in tiny_study.rglob("*"))

    @fuzz_settings("study", size)
    @given(study_damage(entries))
    def case(edits):
        CASES["study", size] += 1
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "study"
            shutil.copytree(tiny_study, out)
            _damage(out, edits)
            with contextlib.chdir(tmp):
                check_study(tiny_study, out, edits, tally=("study", size))

    case()
    report_count("study", size)


MODEL = "models/*"
EPISODE = "episodes/kinematic_sine_mppi_s0"
STUDY_DAMAGE = {  # one damage of each kind that broke `study` or `summarize` before: (edits, exit code)
    "episode-json-truncated": ([("truncate", f"{EPISODE}.json", 0.5)], 0),  # was JSONDecodeError
    "episode-json-other": ([("json", f"{EPISODE}.json", "{}")], 0),  # was KeyError 'failed'
    "error-json-empty": ([("stray", f"{EPISODE}.error.json", b"")], 0),  # was JSONDecodeError
    "episode-npz-empty": ([("empty", f"{EPISODE}.npz", None)], 0),  # was EOFError in EpisodeLog.load
    "training-json-other": ([("json", f"{MODEL}/training.json", "{}")], 0),  # was KeyError 'rounds'
    "model-pt-deleted": ([("delete", f"{MODEL}/model.pt", None)], 0),  # was OSError: folder not empty
    "config-not-utf8": ([("random", "config.toml", b"\xff")], 2),  # was UnicodeDecodeError
    "folder-is-a-file": ([("empty", "figures", None)], 2),  # was FileExistsError
    "plant-config-deleted": ([("delete", "configs/kinematic.toml", None)], 2),  # summarize: was FileNotFoundError
    "recommendation-json-empty": ([("empty", "recommendation.json", None)], 0),  # was JSONDecodeError
    "recommendation-json-other": ([("json", "recommendation.json", '["x"]')], 0),  # was AttributeError
}


@pytest.mark.parametrize("case", sorted(STUDY_DAMAGE))
def test_a_damaged_study_folder_resumes_or_is_refused(case, tiny_study):
    """Each damage that once made ``study`` exit 1 or ``summarize`` raise: a damaged finished unit
    is computed again (and its files are whole afterwards), a damaged study folder is refused in
    one line with nothing written, and ``summarize`` exits 0 or 2."""
    edits, expected = STUDY_DAMAGE[case]
    model = next((tiny_study / "models").iterdir()).relative_to(tiny_study)
    edits = [(op, entry.replace(MODEL, str(model)), arg) for op, entry, arg in edits]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "study"
        shutil.copytree(tiny_study, out)
        _damage(out, edits)
        with contextlib.chdir(tmp):
            assert check_study(tiny_study, out, edits) == expected
        if expected == 0:
            for _, entry, _ in edits:
                target = out / entry
                if entry.endswith(".json") and "error" not in entry:
                    assert json.loads(target.read_text()), entry  # computed again, whole
                if entry.endswith(".npz") or entry.endswith(".pt"):
                    assert target.stat().st_size > 0, entry
