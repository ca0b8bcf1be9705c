"""The bad-input harness (issue 11, item 6): every case below must end with exit code 2 and exactly one line
on stderr, ``PROG: error: ...``, that names what was wrong (the key, option or file) -- never a traceback.

The cases are generated from the things they attack, so a new field or option is attacked too: every numeric
leaf of the plant configuration, of the default gain set and of a scenario gets ``.inf``, ``-.inf`` and
``.nan``; every place a YAML is read gets other encodings, deep nesting and binary garbage; every number
option of every CLI gets NaN, infinity and values out of its range. Most cases call ``main(argv)`` in-process;
a few run the installed entry points as subprocesses to prove the same of a real process.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.cli import ctrl as ctrl_cli
from hil.cli import main as hil_cli
from hil.cli import plant as plant_cli
from hil.config import DEFAULT_GAINS_CONFIG, SCENARIO_DIR, PlantConfig

REPO = Path(__file__).resolve().parents[2]
ENTRIES = {"hil": hil_cli.main, "hil-plant": plant_cli.main, "hil-ctrl": ctrl_cli.main}
NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _numeric_leaves(tree: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    if isinstance(tree, dict):
        for key, val in tree.items():
            yield from _numeric_leaves(val, (*path, str(key)))
    elif isinstance(tree, list):
        for i, val in enumerate(tree):
            yield from _numeric_leaves(val, (*path, str(i)))
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        yield path


def _set(tree: Any, path: tuple[str, ...], value: Any) -> Any:
    """A deep copy of ``tree`` with the leaf at ``path`` replaced."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(tree, list):
        return [(_set(v, rest, value) if i == int(head) else v) for i, v in enumerate(tree)]
    return {k: (_set(v, rest, value) if k == head else v) for k, v in tree.items()}


PLANT = PlantConfig().model_dump()
GAINS = yaml.safe_load(DEFAULT_GAINS_CONFIG.read_text())
SCENARIO = yaml.safe_load((SCENARIO_DIR / "paper-load-step.yaml").read_text())
FAULTY = yaml.safe_load((SCENARIO_DIR / "drill-restart.yaml").read_text())


def _yaml_cases() -> list[tuple[str, str, Any, str]]:
    """(id, kind of file, its content, the key the error must name)."""
    cases = []
    for path in _numeric_leaves(PLANT):
        for word, value in NON_FINITE.items():
            cases.append((f"plant-{'.'.join(path)}={word}", "config", _set(PLANT, path, value), ".".join(path)))
    default = GAINS["default"]
    for path in _numeric_leaves(GAINS["sets"][default]):
        for word, value in NON_FINITE.items():
            full = ("sets", default, *path)
            cases.append((f"gains-{'.'.join(path)}={word}", "gains", _set(GAINS, full, value), path[-1]))
    for path in _numeric_leaves(SCENARIO):
        for word, value in NON_FINITE.items():
            cases.append((f"scenario-{'.'.join(path)}={word}", "scenario", _set(SCENARIO, path, value), path[-1]))
    bad_scenarios = {
        "duration-below-one-cycle": ({**SCENARIO, "duration_s": 0.0005, "speed_ref": [{"t": 0, "rpm": 1}],
                                      "load_torque": [], "metrics": {}}, "duration_s"),
        "ramp-inf": ({**SCENARIO, "speed_ref": [{"t": 0, "rpm": 3000, "ramp_s": math.inf}]}, "ramp_s"),
        "fault-shorter-than-a-cycle": (
            {**SCENARIO, "faults": [{"t": 0.5, "kind": "drop", "duration_s": 1e-4}]}, "duration_s"),
        "fault-unknown-message": (
            {**SCENARIO, "faults": [{"t": 0.5, "kind": "drop", "duration_s": 0.1, "message": "NoSuchMsg"}]},
            "NoSuchMsg"),
        "fault-message-of-the-other-node": (
            {**SCENARIO, "faults": [{"t": 0.5, "kind": "drop", "duration_s": 0.1, "node": "plant",
                                     "message": "MCU_CurrentCmd"}]}, "plant does not send MCU_CurrentCmd"),
        "fault-ctrl-on-plant-message": (
            {**SCENARIO, "faults": [{"t": 0.5, "kind": "corrupt-crc", "duration_s": 0.1, "node": "ctrl",
                                     "message": "INV_Feedback"}]}, "ctrl does not send INV_Feedback"),
        "sensor-fault-with-message": (
            {**SCENARIO, "faults": [{"t": 0.5, "kind": "speed-stuck", "duration_s": 0.1,
                                     "message": "INV_Feedback"}]}, "sensor fault"),
        "fault-value-nan": (
            {**SCENARIO, "faults": [{"t": 0.5, "kind": "delay", "duration_s": 0.1, "value": math.nan}]}, "value"),
        "param-inertia-inf": ({**SCENARIO, "params": [{"t": 1.0, "inertia_kgm2": math.inf}]}, "inertia_kgm2"),
        "param-vdc-inf": ({**SCENARIO, "params": [{"t": 1.0, "vdc_v": math.inf}]}, "vdc_v"),
    }
    for name, (content, needle) in bad_scenarios.items():
        cases.append((f"scenario-{name}", "scenario", content, needle))
    for name, patch, needle in (
        ("cycle-100", {"cycle_hz": 100.0, "substep_hz": 20000.0}, "cycle_hz"),
        ("substep-2e9", {"substep_hz": 2e9}, "substep_hz"),
        ("cycle-zero", {"cycle_hz": 0.0}, "cycle_hz"),
    ):
        cases.append((f"plant-{name}", "config", {**PLANT, "simulation": {**PLANT["simulation"], **patch}}, needle))
    return cases


YAML_CASES = _yaml_cases()

#: file contents that are no YAML text at all
BAD_FILES = {
    "utf16": "a: 1\n".encode("utf-16"),
    "latin1": "description: caf\xe9\n".encode("latin-1"),
    "deep-list": b"[" * 5000 + b"]" * 5000,
    "deep-map": b"a: " + b"{a: " * 3000 + b"1" + b"}" * 3000,
    "binary": bytes(range(256)),
    "yaml-error": b"a: [1, 2\nb: }",
    "not-a-mapping": b"- 1\n- 2\n",
}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad-inputs")
    out = {}
    for name, content in BAD_FILES.items():
        out[name] = d / f"{name}.yaml"
        out[name].write_bytes(content)
    out["a-file"] = d / "a-file"
    out["a-file"].write_text("x")
    out["dir"] = d / "dir"
    out["dir"].mkdir()
    out["garbage.rrd"] = d / "garbage.rrd"
    out["garbage.rrd"].write_bytes(bytes(range(256)) * 4)
    out["empty.rrd"] = d / "empty.rrd"
    out["empty.rrd"].write_bytes(b"")
    out["header-only.rrd"] = d / "header-only.rrd"
    out["header-only.rrd"].write_bytes(b"RRF2" + bytes(20))
    out["log"] = d / "ok.log"
    out["log"].write_text("(1.000000) vcan0 060#0000000000000000\n")
    out["secoc.key"] = d / "secoc.key"
    out["secoc.key"].write_text("00112233445566778899aabbccddeeff\n")
    return out


def _fill(argv: list[str], files: dict[str, Path]) -> list[str]:
    """``{name}`` in an argument becomes the path of the prepared file ``name``."""
    out = []
    for arg in argv:
        for name, path in files.items():
            arg = arg.replace("{" + name + "}", str(path))
        out.append(arg)
    return out


def _call(entry: str, argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = ENTRIES[entry](argv)
    _out, err = capsys.readouterr()
    return rc, err


def _assert_one_line(rc: int, err: str, prog: str, needle: str) -> None:
    """Exit 2, one line ``PROG[ SUBCOMMAND]: error: ...`` naming ``needle``, no traceback."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert rc == 2, (rc, err)
    assert len(lines) == 1, err
    head, sep, _ = lines[0].partition(": error: ")
    assert sep and head.split(" ")[0] == prog, err
    assert needle in lines[0], (needle, err)


# ---------------------------------------------------------------------------------- values in the YAML
@pytest.mark.parametrize("case", YAML_CASES, ids=[c[0] for c in YAML_CASES])
def test_bad_values_in_a_yaml_file_are_one_line(case, tmp_path: Path, capsys) -> None:
    _id, kind, content, needle = case
    path = tmp_path / f"{kind}.yaml"
    path.write_text(yaml.safe_dump(content))
    opt = {"config": ["--config", str(path)], "gains": ["--gains-file", str(path)], "scenario": []}[kind]
    scenario = str(path) if kind == "scenario" else "paper-load-step"
    rc, err = _call("hil", ["sim", scenario, "-c", "smc-smdo", *opt], capsys)
    _assert_one_line(rc, err, "hil", needle)


# ------------------------------------------------------------- files that are no YAML, in every place
PLACES = {
    "sim-scenario": ("hil", lambda f: ["sim", str(f), "-c", "pi"]),
    "sim-config": ("hil", lambda f: ["sim", "paper-load-step", "-c", "pi", "--config", str(f)]),
    "sim-gains": ("hil", lambda f: ["sim", "paper-load-step", "-c", "pi", "--gains-file", str(f)]),
    "run-scenario": ("hil", lambda f: ["run", str(f), "-c", "pi"]),
    "run-config": ("hil", lambda f: ["run", "paper-load-step", "-c", "pi", "--config", str(f)]),
    "run-gains": ("hil", lambda f: ["run", "paper-load-step", "-c", "pi", "--gains-file", str(f)]),
    "plant-scenario": ("hil-plant", lambda f: ["--bus", "virtual:bad", "--scenario", str(f)]),
    "plant-config": ("hil-plant", lambda f: ["--bus", "virtual:bad", "--config", str(f)]),
    "ctrl-gains": ("hil-ctrl", lambda f: ["--bus", "virtual:bad", "--gains-file", str(f)]),
    "ctrl-scenario": ("hil-ctrl", lambda f: ["--bus", "virtual:bad", "--scenario", str(f)]),
}
FILE_CASES = [(p, b) for p in PLACES for b in BAD_FILES if not (b == "not-a-mapping" and "scenario" in p)]


@pytest.mark.parametrize("place,bad", FILE_CASES, ids=[f"{p}-{b}" for p, b in FILE_CASES])
def test_files_that_are_no_yaml_text_are_one_line_in_every_place(place, bad, files, capsys) -> None:
    entry, argv = PLACES[place]
    rc, err = _call(entry, argv(files[bad]), capsys)
    _assert_one_line(rc, err, entry, f"{bad}.yaml")


# -------------------------------------------------------------------------------------- CLI numbers
NUMBER_CASES = [
    ("hil-plant", ["--bus", "virtual:bad", "--cmd-timeout-ms", v], "--cmd-timeout-ms")
    for v in ("nan", "inf", "-inf", "-1", "0", "abc", "")
] + [
    ("hil-plant", ["--bus", "virtual:bad", "--resync-frames", v], "--resync-frames") for v in ("0", "-3", "1.5", "nan")
] + [
    ("hil-plant", ["--bus", "virtual:bad", "--wait-peer", v], "--wait-peer") for v in ("nan", "inf", "-1")
] + [
    ("hil-ctrl", ["--bus", "virtual:bad", "--fb-timeout-ms", v], "--fb-timeout-ms") for v in ("nan", "inf", "0", "-5")
] + [
    ("hil-ctrl", ["--bus", "virtual:bad", "--duration", v], "--duration") for v in ("nan", "inf", "-1", "0")
] + [
    ("hil", ["fault", "flood", "--bus", "virtual:bad", opt, v], opt)
    for opt, vals in (("--delay", ("-1", "nan", "inf")), ("--rate", ("nan", "0", "-10", "inf")),
                      ("--duration", ("nan", "0", "-1", "inf")), ("--count", ("0", "-1", "1e3", "nan")),
                      ("--seed", ("nan", "x")))
    for v in vals
] + [
    ("hil", ["run", "paper-load-step", "-c", "pi", opt, v], opt)
    for opt in ("--kill-ctrl-at", "--restart-after") for v in ("nan", "inf", "-1", "x")
] + [
    ("hil", ["replay", "{log}", "--bus", "virtual:bad", opt, v], opt)
    for opt, vals in (("--speed", ("nan", "inf", "0", "-1")), ("--count", ("0", "-2", "nan")))
    for v in vals
]


@pytest.mark.parametrize("entry,argv,needle", NUMBER_CASES,
                         ids=[f"{e}-{' '.join(a[-2:])}" for e, a, _n in NUMBER_CASES])
def test_every_cli_number_is_validated(entry, argv, needle, files, capsys) -> None:
    rc, err = _call(entry, _fill(argv, files), capsys)
    _assert_one_line(rc, err, entry, needle)


# ------------------------------------------------------------------ buses, recordings, output places
OTHER_CASES = [
    ("kvaser-plant", "hil-plant", ["--bus", "kvaser:0", "--no-rt"], "kvaser"),
    ("kvaser-ctrl", "hil-ctrl", ["--bus", "kvaser:0", "--no-rt"], "kvaser"),
    ("kvaser-fault", "hil", ["fault", "flood", "--bus", "kvaser:0"], "kvaser"),
    ("kvaser-replay", "hil", ["replay", "{log}", "--bus", "kvaser:0"], "kvaser"),
    ("unknown-interface", "hil-plant", ["--bus", "nosuchiface:0", "--no-rt"], "nosuchiface"),
    ("view-garbage", "hil", ["view", "{garbage.rrd}"], "garbage.rrd"),
    ("view-empty", "hil", ["view", "{empty.rrd}"], "empty.rrd"),
    ("view-header-only", "hil", ["view", "{header-only.rrd}"], "header-only.rrd"),
    ("view-yaml", "hil", ["view", "{utf16}"], "utf16.yaml"),
    ("view-missing", "hil", ["view", "{dir}/none.rrd"], "none.rrd"),
    ("view-dir-without-run", "hil", ["view", "{dir}"], "run.rrd"),
    ("sim-out-is-a-file", "hil", ["sim", "paper-load-step", "-c", "pi", "--out", "{a-file}"], "a-file"),
    ("sim-out-under-a-file", "hil", ["sim", "paper-load-step", "-c", "pi", "--out", "{a-file}/x"], "a-file"),
    ("run-out-is-a-file", "hil", ["run", "paper-load-step", "-c", "pi", "--out", "{a-file}"], "a-file"),
    ("run-out-under-a-file", "hil", ["run", "paper-load-step", "-c", "pi", "--out", "{a-file}/x/y"], "a-file"),
    ("report-out-is-a-file", "hil", ["report", "--out", "{a-file}"], "a-file"),
    ("run-all-out-is-a-file", "hil", ["run-all", "--out", "{a-file}"], "a-file"),
    ("plant-rrd-under-a-file", "hil-plant", ["--bus", "virtual:bad", "--rrd", "{a-file}/p.rrd"], "--rrd"),
    ("plant-signals-is-a-dir", "hil-plant", ["--bus", "virtual:bad", "--signals", "{dir}"], "--signals"),
    ("plant-log-under-a-file", "hil-plant", ["--bus", "virtual:bad", "--can-log", "{a-file}/b.log"], "--can-log"),
    ("ctrl-stats-under-a-file", "hil-ctrl", ["--bus", "virtual:bad", "--stats", "{a-file}/c.json"], "--stats"),
    ("run-unknown-gain-set", "hil", ["run", "paper-load-step", "-c", "pi", "--gains", "nope"], "nope"),
    ("run-gains-file-missing", "hil", ["run", "paper-load-step", "-c", "pi", "--gains-file", "{dir}/g.yaml"],
     "g.yaml"),
    # the authenticated profile: a key that is missing, not 128 bits, or with a DBC that is not the profile's
    ("plant-secoc-key-missing", "hil-plant", ["--bus", "virtual:bad", "--secoc-key", "{dir}/k.key"], "k.key"),
    ("ctrl-secoc-key-short", "hil-ctrl", ["--bus", "virtual:bad", "--secoc-key", "{log}"], "128-bit"),
    ("plant-secoc-key-is-a-dir", "hil-plant", ["--bus", "virtual:bad", "--secoc-key", "{dir}"], "--secoc-key"),
    ("fault-secoc-key-garbage", "hil", ["fault", "flood", "--bus", "virtual:bad", "--secoc-key", "{garbage.rrd}"],
     "--secoc-key"),
    ("plant-secoc-dbc-without-key", "hil-plant", ["--bus", "virtual:bad", "--dbc", str(REPO / "dbc" / "hil_ev_fd_secoc.dbc")],
     "--secoc-key"),
    ("ctrl-secoc-key-classical-dbc", "hil-ctrl", ["--bus", "virtual:bad", "--dbc", str(REPO / "dbc" / "hil_ev.dbc"),
                                                  "--secoc-key", "{secoc.key}"], "not the authenticated profile"),
]


@pytest.mark.parametrize("case", OTHER_CASES, ids=[c[0] for c in OTHER_CASES])
def test_bad_buses_recordings_and_output_places_are_one_line(case, files, capsys) -> None:
    _id, entry, argv, needle = case
    rc, err = _call(entry, _fill(argv, files), capsys)
    _assert_one_line(rc, err, entry, needle)


def test_the_harness_holds_at_least_150_cases() -> None:
    total = len(YAML_CASES) + len(FILE_CASES) + len(NUMBER_CASES) + len(OTHER_CASES) + len(SUBPROCESS_CASES)
    assert total >= 150, total


# ---------------------------------------------------------------------- real processes, real entry points
SUBPROCESS_CASES = [
    (["hil-plant", "--bus", "kvaser:0", "--no-rt"], "kvaser"),
    (["hil-plant", "--bus", "virtual:bad", "--cmd-timeout-ms", "nan"], "--cmd-timeout-ms"),
    (["hil", "fault", "flood", "--bus", "virtual:bad", "--delay", "-1"], "--delay"),
    (["hil", "sim", "{utf16}", "-c", "pi"], "utf16.yaml"),
    (["hil", "sim", "{deep-list}", "-c", "pi"], "deep-list.yaml"),
    (["hil", "view", "{garbage.rrd}"], "garbage.rrd"),
]


@pytest.mark.parametrize("argv,needle", SUBPROCESS_CASES, ids=[" ".join(a[:3]) for a, _n in SUBPROCESS_CASES])
def test_real_processes_print_one_line_and_exit_2(argv, needle, files) -> None:
    mod = {"hil": "hil.cli.main", "hil-plant": "hil.cli.plant", "hil-ctrl": "hil.cli.ctrl"}[argv[0]]
    proc = subprocess.run([sys.executable, "-m", mod, *_fill(argv[1:], files)], capture_output=True, text=True,
                          timeout=120, cwd=REPO, stdin=subprocess.DEVNULL)
    _assert_one_line(proc.returncode, proc.stderr, argv[0], needle)


def test_every_config_model_of_the_rig_refuses_infinities() -> None:
    """pydantic's own switch, on every model under hil/ (wherever it is declared), not field by field."""
    import importlib
    import pkgutil

    import pydantic

    import hil

    for mod in pkgutil.walk_packages(hil.__path__, "hil."):
        if not mod.name.startswith(("hil.cli", "hil.daemon")):
            importlib.import_module(mod.name)
    seen = []
    todo = list(pydantic.BaseModel.__subclasses__())
    while todo:
        cls = todo.pop()
        todo += cls.__subclasses__()
        if cls.__module__.startswith("hil."):
            seen.append(cls)
            assert cls.model_config.get("allow_inf_nan") is False, f"{cls.__module__}.{cls.__qualname__}"
    assert len(seen) >= 10, seen
