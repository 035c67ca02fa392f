"""Runs as data: closed-loop runs saved to a file and loaded back as the `SimulationResult`
that `simulate` returns.

Two formats, chosen by the file's suffix:

- ``.parquet`` (pyarrow): one row per sample and run, columns ``run`` (the run's label), ``t``,
  then per signal and joint ``<signal>.<joint name>`` for q, v, q_ref, tau_cmd, tau and error
  (q_ref - q), each field's metadata giving its signal, joint and unit (rad or m, rad/s or m/s,
  N·m or N), ``q_hat`` and ``v_hat`` (the controller's estimate, `SimulationResult.q_hat`;
  null for a run whose controller gives none), then step_time_s, plant_time_s, sample_time_s
  (null where the loop did not time them). The schema's metadata ``npgmv_robotics`` is a JSON document (`RUN_FORMAT`): the
  joints, each run's label, controller, Ts, wall time, the inputs of its metrics and the
  metrics printed at run time, the scenario and the package versions.
- ``.mcap``: a ROS 2 bag (rosbag2, MCAP storage, one file: what Foxglove opens and
  ``ros2 bag info/play`` read), written and read with rosbags. Per run, in the namespace
  ``/<label as a name>``: ``measured`` and ``reference`` (sensor_msgs/JointState: q, v and the
  applied torque; q_ref), ``command`` (JointState, effort = tau_cmd), ``estimate`` (JointState:
  q_hat, v_hat; for a controller that gives one) and ``timing``
  (std_msgs/Float64MultiArray: t, step, plant and sample time in s) for the exact numbers;
  ``/npgmv_robotics/metadata`` (std_msgs/String, once) holds the JSON document.

Floats are stored as float64 in both, so a run loaded back gives the same metrics bit for bit
(`saved_metrics`). pyarrow and rosbags are imported only when a file is written or read.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from npgmv_robotics.errors import BadArgument, DependencyError
from npgmv_robotics.loop.simulate import SimulationResult

__all__ = [
    "RUN_FORMAT",
    "RUN_SUFFIXES",
    "SIGNALS",
    "SavedRun",
    "joint_units",
    "save_runs",
    "read_runs",
    "load_run",
    "saved_metrics",
]

RUN_FORMAT = "npgmv_robotics.run/1"
RUN_SUFFIXES = (".parquet", ".mcap")
META_KEY = b"npgmv_robotics"
META_TOPIC = "/npgmv_robotics/metadata"
#: signal -> (which unit of the joint, what it is)
SIGNALS = {
    "q": ("position", "measured joint coordinates"),
    "v": ("velocity", "joint velocities"),
    "q_ref": ("position", "reference joint coordinates"),
    "tau_cmd": ("effort", "commanded torque (before saturation and delay)"),
    "tau": ("effort", "applied torque"),
    "error": ("position", "tracking error q_ref - q"),
}
#: the controller's estimate, saved when its run has one (signal -> unit, what it is)
ESTIMATES = {
    "q_hat": ("position", "estimated joint coordinates (the controller's state estimate)"),
    "v_hat": ("velocity", "estimated joint velocities (the controller's state estimate)"),
}
TIMES = ("step_time_s", "plant_time_s", "sample_time_s")
NEEDS_PARQUET = 'needs pyarrow: pip install "npgmv-robotics[runs]"'
NEEDS_BAG = 'needs rosbags: pip install "npgmv-robotics[runs]"'


@dataclass(frozen=True)
class SavedRun:
    """One run in a run file: its label ("PD", "N = 10", "npgmv N=10"), the result, the inputs
    its metrics were computed with (`metrics`' keywords: tau_limit, horizon, position_limits,
    meas_noise_std, predicted) and the metrics printed at run time (None if not given)."""

    label: str
    result: SimulationResult
    inputs: dict[str, Any] = field(default_factory=dict)
    record: dict[str, Any] | None = None


def joint_units(kind: str) -> dict[str, str]:
    """The units of a joint of this kind ('prismatic': m, m/s, N; otherwise rad, rad/s, N·m)."""
    if kind == "prismatic":
        return {"position": "m", "velocity": "m/s", "effort": "N"}
    return {"position": "rad", "velocity": "rad/s", "effort": "N·m"}


def _format(path: str | os.PathLike) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in RUN_SUFFIXES:
        raise BadArgument("path", f"{str(path)!r} must end in {', '.join(RUN_SUFFIXES)}")
    return suffix


def _unique(names: Sequence[str]) -> list[str]:
    """Joint names made unique (a joint of several coordinates repeats its name: name_1, ...)."""
    out = []
    for j, name in enumerate(names):
        count = list(names).count(name)
        out.append(name if count == 1 else f"{name}_{list(names)[: j + 1].count(name)}")
    return out


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return repr(value)  # "inf", "nan": JSON has no infinity
    if isinstance(value, Path):
        return str(value)
    return value


def _floats(value: Any) -> Any:
    """`_plain`'s "inf"/"-inf"/"nan" strings back to floats, in lists."""
    if isinstance(value, list):
        return [_floats(v) for v in value]
    if value in ("inf", "-inf", "nan"):
        return float(value)
    return value


def _document(runs: Sequence[SavedRun], names: list[str], kinds: list[str], meta: dict) -> dict:
    return {
        "format": RUN_FORMAT,
        "joints": [{"name": n, "kind": k, **joint_units(k)} for n, k in zip(names, kinds)],
        "runs": [
            {
                "label": r.label,
                "controller": r.result.controller,
                "ts": float(r.result.ts),
                "wall_s": float(r.result.wall_s),
                "horizon": r.result.horizon,
                "estimate": r.result.q_hat is not None,
                "samples": int(np.asarray(r.result.t).shape[0]),
                "inputs": _plain(r.inputs),
                "record": _plain(r.record),
            }
            for r in runs
        ],
        **_plain(meta),
    }


def _checked_runs(runs: Sequence[SavedRun], joint_names: Sequence[str], kinds: Sequence[str]):
    if not runs:
        raise BadArgument("runs", "nothing to save (no runs)")
    labels = [r.label for r in runs]
    if len(set(labels)) != len(labels):
        raise BadArgument("runs", f"labels must differ, got {labels}")
    nv = np.asarray(runs[0].result.q).shape[1]
    if len(joint_names) != nv or len(kinds) != nv:
        raise BadArgument(
            "joint_names",
            f"{len(joint_names)} names and {len(kinds)} kinds for {nv} joint coordinates",
        )
    for r in runs:
        if np.asarray(r.result.q).shape[1] != nv:
            raise BadArgument("runs", f"run {r.label!r} has another number of joints")


def save_runs(
    path: str | os.PathLike,
    runs: Sequence[SavedRun],
    joint_names: Sequence[str],
    joint_kinds: Sequence[str],
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write `runs` (all of the same arm: `joint_names`, `joint_kinds` per joint coordinate) to
    `path`, a .parquet or .mcap file (see the module's docstring), with `metadata` (plain data:
    the scenario, the versions) in its JSON document. Returns the path written. Overwrites."""
    fmt = _format(path)
    _checked_runs(runs, joint_names, joint_kinds)
    names = _unique([str(n) for n in joint_names])
    document = _document(runs, names, [str(k) for k in joint_kinds], metadata or {})
    if fmt == ".parquet":
        _write_parquet(Path(path), runs, names, list(joint_kinds), document)
    else:
        _write_bag(Path(path), runs, names, document)
    return Path(path)


def _signals(result: SimulationResult) -> dict[str, np.ndarray]:
    q, q_ref = np.asarray(result.q, float), np.asarray(result.q_ref, float)
    return {
        "q": q,
        "v": np.asarray(result.v, float),
        "q_ref": q_ref,
        "tau_cmd": np.asarray(result.tau_cmd, float),
        "tau": np.asarray(result.tau, float),
        "error": q_ref - q,
    }


def _write_parquet(path: Path, runs, names: list[str], kinds: list[str], document: dict) -> None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise DependencyError(f"writing {path.name} {NEEDS_PARQUET}") from None
    fields = [pa.field("run", pa.string()), pa.field("t", pa.float64())]
    columns: dict[str, Any] = {}
    columns["run"] = [r.label for r in runs for _ in range(len(r.result.t))]
    columns["t"] = np.concatenate([np.asarray(r.result.t, float) for r in runs])
    signals = [_signals(r.result) for r in runs]
    for signal, (unit_kind, what) in SIGNALS.items():
        for j, (name, kind) in enumerate(zip(names, kinds)):
            column = f"{signal}.{name}"
            meta = {"signal": signal, "joint": name, "unit": joint_units(kind)[unit_kind]}
            fields.append(pa.field(column, pa.float64(), metadata={**meta, "what": what}))
            columns[column] = np.concatenate([s[signal][:, j] for s in signals])
    if any(r.result.q_hat is not None for r in runs):
        for signal, (unit_kind, what) in ESTIMATES.items():
            for j, (name, kind) in enumerate(zip(names, kinds)):
                column = f"{signal}.{name}"
                meta = {"signal": signal, "joint": name, "unit": joint_units(kind)[unit_kind]}
                fields.append(pa.field(column, pa.float64(), metadata={**meta, "what": what}))
                data = np.concatenate(
                    [
                        np.full(len(r.result.t), np.nan)
                        if getattr(r.result, signal) is None
                        else np.asarray(getattr(r.result, signal), float)[:, j]
                        for r in runs
                    ]
                )
                columns[column] = pa.array(data, mask=np.isnan(data), type=pa.float64())
    for name in TIMES:
        fields.append(pa.field(name, pa.float64(), metadata={"unit": "s"}))
        parts = []
        for r in runs:
            value = getattr(r.result, name)
            n = len(r.result.t)
            parts.append(np.full(n, np.nan) if value is None else np.asarray(value, float))
        data = np.concatenate(parts)
        columns[name] = pa.array(data, mask=np.isnan(data), type=pa.float64())
    schema = pa.schema(fields, metadata={META_KEY: json.dumps(document).encode()})
    table = pa.table([columns[f.name] for f in fields], schema=schema)
    pq.write_table(table, path)


def _namespace(label: str) -> str:
    """A run's label as a ROS name: lower case, [a-z0-9_], starting with a letter."""
    name = re.sub(r"[^a-z0-9]+", "_", label.lower()).strip("_") or "run"
    return name if name[0].isalpha() else f"run_{name}"


def _typestore():
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise DependencyError(f"a ROS 2 bag {NEEDS_BAG}") from None
    return get_typestore(Stores.ROS2_HUMBLE)


def _write_bag(path: Path, runs, names: list[str], document: dict) -> None:
    store = _typestore()
    from rosbags.rosbag2 import StoragePlugin, Writer

    types = store.types
    JointState, Header = types["sensor_msgs/msg/JointState"], types["std_msgs/msg/Header"]
    Time, String = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/String"]
    Array, Layout = types["std_msgs/msg/Float64MultiArray"], types["std_msgs/msg/MultiArrayLayout"]
    Dim = types["std_msgs/msg/MultiArrayDimension"]
    serialize, empty = store.serialize_cdr, np.zeros(0)
    timing_layout = Layout([Dim("t_step_plant_sample_s", 4, 4)], 0)
    spaces = [_namespace(r.label) for r in runs]
    if len(set(spaces)) != len(spaces):
        raise BadArgument("runs", f"labels {[r.label for r in runs]} give the same ROS names")
    document = {**document, "namespaces": dict(zip(spaces, (r.label for r in runs)))}
    with tempfile.TemporaryDirectory(prefix=".bag.", dir=path.parent) as folder:
        bag = Path(folder) / path.stem
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            text = json.dumps(document)
            writer.set_custom_data("npgmv_robotics", text)
            meta = writer.add_connection(META_TOPIC, String.__msgtype__, typestore=store)
            writer.write(meta, 0, serialize(String(text), String.__msgtype__))
            for space, run in zip(spaces, runs):
                topics = {
                    topic: writer.add_connection(f"/{space}/{topic}", kind, typestore=store)
                    for topic, kind in (
                        ("measured", JointState.__msgtype__),
                        ("reference", JointState.__msgtype__),
                        ("command", JointState.__msgtype__),
                        ("timing", Array.__msgtype__),
                    )
                    + (
                        (("estimate", JointState.__msgtype__),)
                        if run.result.q_hat is not None
                        else ()
                    )
                }
                r, s = run.result, _signals(run.result)
                t = np.asarray(r.t, float)
                times = [
                    np.full(len(t), np.nan) if getattr(r, n) is None else np.asarray(getattr(r, n))
                    for n in TIMES
                ]
                for i, ti in enumerate(t):
                    stamp = int(round(ti * 1e9))
                    header = Header(Time(stamp // 10**9, stamp % 10**9), "")
                    messages = {
                        "measured": JointState(header, names, s["q"][i], s["v"][i], s["tau"][i]),
                        "reference": JointState(header, names, s["q_ref"][i], empty, empty),
                        "command": JointState(header, names, empty, empty, s["tau_cmd"][i]),
                    }
                    if r.q_hat is not None and r.v_hat is not None:
                        messages["estimate"] = JointState(
                            header, names, r.q_hat[i], r.v_hat[i], empty
                        )
                    for topic, message in messages.items():
                        writer.write(topics[topic], stamp, serialize(message, message.__msgtype__))
                    data = np.array([ti, times[0][i], times[1][i], times[2][i]], dtype=float)
                    writer.write(
                        topics["timing"],
                        stamp,
                        serialize(Array(timing_layout, data), Array.__msgtype__),
                    )
        os.replace(bag / f"{path.stem}.mcap", path)


def read_runs(path: str | os.PathLike) -> tuple[list[SavedRun], dict[str, Any]]:
    """The runs of a run file (.parquet or .mcap, as `save_runs` writes them) and its JSON
    document (joints, runs, scenario, versions). A missing file is FileNotFoundError; a file
    that is not a run file, one BadArgument naming it."""
    fmt = _format(path)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file", str(path))
    return _read_parquet(path) if fmt == ".parquet" else _read_bag(path)


def _not_a_run(path: Path, why: str) -> BadArgument:
    return BadArgument("path", f"{str(path)!r} is not a run saved by npgmv-robotics ({why})")


def _parsed(path: Path, text: bytes | str | None) -> dict:
    if text is None:
        raise _not_a_run(path, "no npgmv_robotics metadata")
    try:
        document = json.loads(text)
    except ValueError:
        raise _not_a_run(path, "its metadata is not JSON") from None
    if not isinstance(document, dict) or document.get("format") != RUN_FORMAT:
        raise _not_a_run(path, f"format is not {RUN_FORMAT}")
    return document


def _run(entry: dict, columns: dict[str, np.ndarray], names: list[str]) -> SavedRun:
    def stacked(signal: str) -> np.ndarray:
        return np.column_stack([columns[f"{signal}.{n}"] for n in names])

    times = {}
    for name in TIMES:
        value = columns.get(name)
        times[name] = None if value is None or np.all(np.isnan(value)) else np.asarray(value)
    estimate = bool(entry.get("estimate")) and all(
        f"{signal}.{n}" in columns for signal in ESTIMATES for n in names
    )
    horizon = entry.get("horizon")
    result = SimulationResult(
        entry["controller"],
        float(entry["ts"]),
        np.asarray(columns["t"], float),
        stacked("q"),
        stacked("v"),
        stacked("q_ref"),
        stacked("tau"),
        stacked("tau_cmd"),
        times["step_time_s"] if times["step_time_s"] is not None else np.zeros(len(columns["t"])),
        float(entry["wall_s"]),
        times["plant_time_s"],
        times["sample_time_s"],
        None if horizon is None else int(horizon),
        stacked("q_hat") if estimate else None,
        stacked("v_hat") if estimate else None,
    )
    inputs = {k: _floats(v) for k, v in (entry.get("inputs") or {}).items()}
    return SavedRun(entry["label"], result, inputs, entry.get("record"))


def _read_parquet(path: Path) -> tuple[list[SavedRun], dict]:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise DependencyError(f"reading {path.name} {NEEDS_PARQUET}") from None
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow's ArrowInvalid and friends: not a Parquet file
        raise _not_a_run(path, type(exc).__name__) from None
    document = _parsed(path, (table.schema.metadata or {}).get(META_KEY))
    names = [j["name"] for j in document["joints"]]
    labels = np.asarray(table.column("run").to_pylist(), dtype=object)
    runs = []
    for entry in document["runs"]:
        rows = np.nonzero(labels == entry["label"])[0]
        part = table.take(rows)
        columns = {
            name: part.column(name).to_numpy(zero_copy_only=False).astype(float)
            for name in part.column_names
            if name != "run"
        }
        runs.append(_run(entry, columns, names))
    return runs, document


def _read_bag(path: Path) -> tuple[list[SavedRun], dict]:
    store = _typestore()
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags' ReaderError and what a broken file raises
        raise _not_a_run(path, f"{type(exc).__name__}: {exc}") from None
    try:
        meta = [c for c in reader.connections if c.topic == META_TOPIC]
        text = None
        for con, _, raw in reader.messages(connections=meta):
            text = store.deserialize_cdr(raw, con.msgtype).data
        document = _parsed(path, text)
        names = [j["name"] for j in document["joints"]]
        runs = []
        for space, label in document["namespaces"].items():
            entry = next(e for e in document["runs"] if e["label"] == label)
            series: dict[str, list] = {
                k: [] for k in ("measured", "reference", "command", "timing", "estimate")
            }
            wanted = [c for c in reader.connections if c.topic.startswith(f"/{space}/")]
            for con, _, raw in reader.messages(connections=wanted):
                series[con.topic.rsplit("/", 1)[1]].append(store.deserialize_cdr(raw, con.msgtype))
            timing = np.array([m.data for m in series["timing"]], dtype=float).reshape(-1, 4)
            columns: dict[str, np.ndarray] = {"t": timing[:, 0]}
            for k, name in enumerate(TIMES, start=1):
                columns[name] = timing[:, k]
            for signal, topic, part in (
                ("q", "measured", "position"),
                ("v", "measured", "velocity"),
                ("tau", "measured", "effort"),
                ("q_ref", "reference", "position"),
                ("tau_cmd", "command", "effort"),
                *(
                    (("q_hat", "estimate", "position"), ("v_hat", "estimate", "velocity"))
                    if series["estimate"]
                    else ()
                ),
            ):
                values = np.array([getattr(m, part) for m in series[topic]], dtype=float)
                for j, name in enumerate(names):
                    columns[f"{signal}.{name}"] = values.reshape(len(series[topic]), -1)[:, j]
            runs.append(_run(entry, columns, names))
    finally:
        reader.close()
    return runs, document


def load_run(path: str | os.PathLike, run: str | None = None) -> SimulationResult:
    """The `SimulationResult` of a run saved by ``npgmv-robotics run --out`` or ``compare --out``
    (or `save_runs`): the file's only run, or the run labelled `run` ("PD", "N = 10") in a file
    of several. A missing file is FileNotFoundError; a file that is not a run file, or a label
    it does not hold, one BadArgument naming it."""
    runs, _ = read_runs(path)
    labels = [r.label for r in runs]
    if run is None:
        if len(runs) > 1:
            raise BadArgument("run", f"{str(path)!r} holds {len(runs)} runs: name one of {labels}")
        return runs[0].result
    for saved in runs:
        if saved.label == run:
            return saved.result
    raise BadArgument("run", f"{str(path)!r} holds no run {run!r}: its runs are {labels}")


def saved_metrics(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The metrics of each run of a run file, computed again from its samples with the inputs
    saved beside them (`metrics`), with the keys the run's record had beyond the metrics
    (realtime, robot_link) copied from it. They equal what the run printed."""
    from npgmv_robotics.loop.metrics import METRIC_KEYS, metrics

    records = []
    for saved in read_runs(path)[0]:
        inputs = dict(saved.inputs)
        limits = inputs.pop("position_limits", None)
        predicted = inputs.pop("predicted", None)
        record = metrics(
            saved.result,
            _floats(inputs.pop("tau_limit", float("inf"))),
            horizon=inputs.pop("horizon", None),
            position_limits=None if limits is None else (np.array(limits[0]), np.array(limits[1])),
            meas_noise_std=float(inputs.pop("meas_noise_std", 0.0)),
            predicted=None if predicted is None else (float(predicted[0]), predicted[1]),
        )
        for key, value in (saved.record or {}).items():
            if key not in METRIC_KEYS and key not in record:
                record[key] = value
        records.append(record)
    return records
