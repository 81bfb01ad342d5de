"""Training-run output and the exported policy file (the contract every trainer writes to).

A training run directory RUN holds:
- `policy_layers.npz`: arrays `W0, b0, W1, b1, …` (float32 or float64) of the deterministic
  actor: h = obs; h = act(W h + b) for every layer but the last; a = tanh(W_last h + b_last)
  (8 outputs, the normalised action in [−1, 1]); rates = a · a_max.
- `run.json`: at least `algo`, `seed`, `iterations`, `activation` ("relu" | "tanh" | "elu"),
  `observation` (= `ObservationLayout.to_dict()`), `boom_fingerprint`, `source_revision`,
  `wall_time_s`, `cpu`, `command`, `config` (dict), optionally `eval` (figures).

- `average_layers.npz` (only where the run compared weight averages, `actor_average_candidates`):
  every compared actor's layers, keyed `LABEL/W0, LABEL/b0, …` (LABEL: `learn.config.average_label`,
  for the rows of `run.json`'s `eval_average_candidates`), so that the one a validation rule chose
  can be exported (`export_run(..., average=LABEL)`) without torch.

Both are written by `write_run_policy`, which every trainer calls. `export_run` turns a run into
the ONE file the daemon loads (`boomd.policy`, SPEC §4: no pickle, weights plus metadata) and an
ONNX twin checked against the numpy runtime. numpy only here, so `boomd export` needs no torch.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from boomd.errors import BoomdError, ValidationError
from boomd.model import BoomModel
from boomd import actuator
from boomd.policy import ACTIVATIONS, FORMAT, load_policy, read_layers, weights_digest
from boomd.task import CONTROL_HZ, ObservationLayout

RUN_JSON = "run.json"
RUN_LAYERS = "policy_layers.npz"
AVERAGE_LAYERS = "average_layers.npz"
REQUIRED_RUN_KEYS = ("algo", "seed", "iterations", "activation", "observation", "boom_fingerprint",
                     "source_revision", "wall_time_s", "cpu", "command", "config")
ONNX_TOLERANCE = 1e-5


def source_revision(repo: Path | None = None) -> str:
    """The git commit of the source tree (with `+dirty` when it has uncommitted changes), or "unknown"."""
    repo = repo or Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10)
        if rev.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                               capture_output=True, text=True, timeout=10)
        return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def cpu_name() -> str:
    """The CPU model and the cores this process may use, for the model card."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import os

        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        import os

        cores = os.cpu_count() or 0
    return f"{name} ({cores} cores visible)"


def command_line() -> str:
    """The command that started this process, as typed (argv[0] shortened to its name)."""
    import shlex

    argv = list(sys.argv)
    root = Path(__file__).resolve().parent.parent
    if argv and argv[0].endswith(".py"):  # `python -m pkg` or `python -m pkg.mod`: name the module
        path = Path(argv[0]).resolve()
        try:
            parts = path.relative_to(root).with_suffix("").parts
            argv[0] = "python -m " + ".".join(parts[:-1] if parts[-1] == "__main__" else parts)
        except ValueError:
            argv[0] = "python " + path.name
    elif argv:
        argv[0] = Path(argv[0]).name
    return " ".join(shlex.quote(a) if i else a for i, a in enumerate(argv))


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor, without importing torch here
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def write_run_policy(run_dir, layers, activation: str, layout: ObservationLayout, model: BoomModel,
                     metadata: dict) -> Path:
    """Write RUN/policy_layers.npz and RUN/run.json (see the module docstring).

    `layers` is a list of (W (out, in), b (out,)) arrays or tensors; `metadata` holds the run's
    keys (algo, seed, iterations, wall_time_s, config, …); observation, activation, boom
    fingerprint, action scale, layer shapes are filled in here, and source revision, cpu and
    command when missing. Raises if a required key is missing or the shapes don't fit.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if activation not in ACTIVATIONS:
        raise ValidationError("activation", f"{activation!r} is not one of {', '.join(ACTIVATIONS)}")
    arrays = {}
    for i, (w, b) in enumerate(layers):
        arrays[f"W{i}"], arrays[f"b{i}"] = _to_numpy(w), _to_numpy(b)
    checked = read_layers(arrays, str(run_dir / RUN_LAYERS))
    if checked[0][0].shape[1] != layout.dim:
        raise ValidationError("layers", f"W0 takes {checked[0][0].shape[1]} inputs, the observation has {layout.dim}")
    if checked[-1][0].shape[0] != model.n_joints:
        raise ValidationError("layers", f"the last layer gives {checked[-1][0].shape[0]} outputs, expected {model.n_joints}")
    run = dict(metadata)
    run.setdefault("source_revision", source_revision())
    run.setdefault("cpu", cpu_name())
    run.setdefault("command", command_line())
    run.setdefault("control_hz", CONTROL_HZ)  # every trainer steps the task at this rate unless it says otherwise
    run.setdefault("actuator_fingerprint", actuator.fingerprint(actuator.ValveParams(), actuator.EncoderParams()))
    run.update({
        "activation": activation,
        "observation": layout.to_dict(),
        "boom_fingerprint": model.fingerprint,  # the structure's (boomd.model): every calibration of it runs the policy
        "action_scale": [float(x) for x in model.a_max],
        "layer_shapes": [list(w.shape) for w, _ in checked],
        "written_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    })
    missing = [k for k in REQUIRED_RUN_KEYS if k not in run]
    if missing:
        raise ValidationError(str(run_dir / RUN_JSON), f"missing {', '.join(missing)}")
    _save_npz(run_dir / RUN_LAYERS, arrays)
    (run_dir / RUN_JSON).write_text(json.dumps(run, indent=2, default=_json_default) + "\n")
    return run_dir


def write_average_layers(run_dir, averages: dict) -> Path:
    """RUN/average_layers.npz from {label: layers} (see the module docstring)."""
    arrays = {f"{label}/{c}{i}": _to_numpy(x) for label, layers in averages.items()
              for i, wb in enumerate(layers) for c, x in zip("Wb", wb)}
    return _save_npz(Path(run_dir) / AVERAGE_LAYERS, arrays)


def _save_npz(path: Path, arrays: dict) -> Path:
    """Write an .npz whole or not at all (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)
    return path


def read_average(run_dir, run: dict, label: str) -> tuple[list, dict]:
    """One compared average of a run: (its layers, its held-out figures from run.json, with the protocol's keys)."""
    from learn.config import average_label, average_order, compared_key, parse_label

    path = Path(run_dir) / AVERAGE_LAYERS
    rows = {compared_key(r): r for r in run.get("eval_average_candidates") or []}
    if not rows:
        raise BoomdError(f"{Path(run_dir) / RUN_JSON}: the run compared no weight averages (actor_average_candidates)")
    try:
        key = parse_label(label)
    except ValueError:
        key = None
    compared = ", ".join(average_label(k) for k in sorted(rows, key=average_order))
    if key not in rows:
        raise BoomdError(f"{Path(run_dir) / RUN_JSON}: no average {label!r}; the run compared {compared}")
    if not path.is_file():
        raise BoomdError(f"{path}: missing, so the run's compared averages cannot be exported (a run that compared "
                         f"them writes it at its end; `boomd train --resume {Path(run_dir) / 'checkpoints' / 'last.pt'}` "
                         "writes it from a finished run's last checkpoint)")
    label = average_label(key)
    with np.load(path, allow_pickle=False) as data:
        arrays = {k.split("/", 1)[1]: data[k] for k in data.files if k.split("/", 1)[0] == label}
        if not arrays:
            raise BoomdError(f"{path}: no layers for {label!r}, which run.json says the run compared")
        layers = read_layers(arrays, f"{path}: {label}")
    protocol = {k: v for k, v in (run.get("eval") or {}).items() if k.startswith("eval_")}  # seed, start, horizon
    return layers, {**rows[key]["held_out"], **protocol}


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def read_run(run_dir) -> tuple[dict, list[tuple[np.ndarray, np.ndarray]]]:
    run_dir = Path(run_dir)
    meta_path, layers_path = run_dir / RUN_JSON, run_dir / RUN_LAYERS
    for p in (meta_path, layers_path):
        if not p.is_file():
            raise BoomdError(f"{run_dir} is not a training run: {p.name} is missing")
    try:
        run = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValidationError(str(meta_path), f"not JSON: {exc}") from None
    missing = [k for k in REQUIRED_RUN_KEYS if k not in run]
    if missing:
        raise ValidationError(str(meta_path), f"missing {', '.join(missing)}")
    with np.load(layers_path, allow_pickle=False) as data:
        layers = read_layers({k: data[k] for k in data.files}, str(layers_path))
    return run, layers


def eval_summary(path) -> dict:
    """The figures of a `boomd eval --json` file, to embed in the exported metadata."""
    path = Path(path)
    try:
        result = json.loads(path.read_text())
        return {"file": path.name, "plan": result["plan"], "start": result["start"], "backend": result["backend"],
                "summary": result["summary"]}
    except (OSError, json.JSONDecodeError, KeyError) as exc:
        raise ValidationError(str(path), f"not a `boomd eval --json` result: {exc}") from None


def export_run(run_dir, out_path, model: BoomModel, evals: list | None = None, onnx: bool = True,
               average: str | None = None) -> dict:
    """Write the policy file (SPEC §4) for a run, load it back through the runtime, and the ONNX twin.
    `average`: one of the weight averages the run compared (its label, e.g. "uniform:30000") instead of
    the run's evaluated actor.

    Returns {"policy": path, "sha256": …, "onnx": path | None, "onnx_max_abs_diff": … | None, "note": …}.
    """
    run, layers = read_run(run_dir)
    training_eval = run.get("eval")
    if average is not None:
        layers, training_eval = read_average(run_dir, run, str(average))
    layout = ObservationLayout.from_dict(run["observation"])
    if run["boom_fingerprint"] != model.fingerprint:
        raise ValidationError(f"{run_dir}/{RUN_JSON}: boom_fingerprint",
                              f"the run was trained for boom {run['boom_fingerprint']}, the model has {model.fingerprint}")
    meta = {
        "format": FORMAT,
        "observation": layout.to_dict(),
        "action_scale": run.get("action_scale", [float(x) for x in model.a_max]),
        "action_units": model.units(),
        "boom_fingerprint": run["boom_fingerprint"],
        "control_hz": run.get("control_hz", CONTROL_HZ),
        "actuator_fingerprint": run.get("actuator_fingerprint"),
        # the limit layer's slew mode it trained behind (learn.bptt; null: none), only where the run records it:
        # an older run's policy leaves it out, and the runtime infers it (PolicyController.trained_behind)
        **({"limits_slew": run["limits_slew"]} if "limits_slew" in run else {}),
        "boom_name": model.name,
        "joint_names": list(model.joint_names),
        "activation": run["activation"],
        "layer_shapes": [list(w.shape) for w, _ in layers],
        "weights_sha256": weights_digest(layers),
        "algo": run["algo"],
        "seed": run["seed"],
        "iterations": run["iterations"],
        "source_revision": run["source_revision"],
        "wall_time_s": run["wall_time_s"],
        "cpu": run["cpu"],
        "command": run["command"],
        "config": run["config"],
        "eval": {"training": training_eval, "boomd_eval": [eval_summary(p) for p in (evals or [])]},
        **({"actor_average": str(average)} if average is not None else {}),
        "exported_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    out_path = Path(out_path)
    if out_path.suffix != ".npz":
        raise BoomdError(f"{out_path}: the policy file must end in .npz")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for i, (w, b) in enumerate(layers):
        arrays[f"W{i}"] = np.ascontiguousarray(w, dtype=np.float32)
        arrays[f"b{i}"] = np.ascontiguousarray(b, dtype=np.float32)
    arrays["metadata"] = np.array(json.dumps(meta, sort_keys=True, default=_json_default))
    _save_npz(out_path, arrays)
    policy = load_policy(out_path, model, layout)  # the runtime must accept what we wrote
    result = {"policy": str(out_path), "sha256": policy.sha256, "weights_sha256": policy.weights_sha256,
              "onnx": None, "onnx_max_abs_diff": None, "note": ""}
    if onnx:
        result.update(export_onnx(policy, out_path.with_suffix(".onnx")))
    return result


# --- ONNX -----------------------------------------------------------------------------------

def onnx_model(policy):
    """An ONNX graph of the actor built from the weights (Gemm + activation per layer, Tanh, × a_max):
    inputs `obs` (N, dim) float32; outputs `action` (N, 8) in [−1, 1] and `rates` (N, 8)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []
    h = "obs"
    last = len(policy.layers) - 1
    op = {"relu": "Relu", "tanh": "Tanh", "elu": "Elu"}[policy.activation]
    for i, (w, b) in enumerate(policy.layers):
        inits += [numpy_helper.from_array(np.asarray(w, np.float32), f"W{i}"),
                  numpy_helper.from_array(np.asarray(b, np.float32), f"b{i}")]
        nodes.append(helper.make_node("Gemm", [h, f"W{i}", f"b{i}"], [f"z{i}"], transB=1))
        out = "action" if i == last else f"h{i}"
        nodes.append(helper.make_node("Tanh" if i == last else op, [f"z{i}"], [out]))
        h = out
    inits.append(numpy_helper.from_array(np.asarray(policy.action_scale, np.float32)[None, :], "action_scale"))
    nodes.append(helper.make_node("Mul", ["action", "action_scale"], ["rates"]))
    graph = helper.make_graph(
        nodes, "boomd_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", policy.obs_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", policy.act_dim]),
         helper.make_tensor_value_info("rates", TensorProto.FLOAT, ["N", policy.act_dim])],
        inits,
    )
    model = helper.make_model(graph, producer_name="boomd", opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = min(model.ir_version, 8)  # readable by older runtimes too
    meta = policy.metadata
    for key in ("format", "boom_fingerprint", "algo", "seed", "iterations", "source_revision", "weights_sha256"):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, str(meta.get(key, policy.weights_sha256 if key == "weights_sha256" else ""))
    entry = model.metadata_props.add()
    entry.key, entry.value = "observation", json.dumps(policy.layout.to_dict())
    onnx.checker.check_model(model)
    return model


def check_onnx(policy, onnx_path, n: int = 256, seed: int = 0) -> float:
    """Max |action_onnx − action_numpy| over random observations (onnxruntime)."""
    import onnxruntime

    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1.0, 1.0, (n, policy.obs_dim)).astype(np.float32)
    sess = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    action, rates = sess.run(["action", "rates"], {"obs": obs})
    return float(max(np.abs(action - policy.act(obs)).max(),
                     np.abs(rates - policy.act(obs) * policy.action_scale.astype(np.float32)).max() / policy.action_scale.max()))


def export_onnx(policy, onnx_path) -> dict:
    """Write the ONNX twin and check it; without onnx/onnxruntime installed, say so and skip."""
    try:
        import onnx
    except ImportError:
        return {"onnx": None, "note": "onnx is not installed (pip install '.[learn]'); ONNX export skipped"}
    onnx_path = Path(onnx_path)
    onnx.save(onnx_model(policy), str(onnx_path))
    try:
        diff = check_onnx(policy, onnx_path)
    except ImportError:
        return {"onnx": str(onnx_path), "onnx_max_abs_diff": None, "note": "onnxruntime is not installed; ONNX file not checked"}
    if not diff <= ONNX_TOLERANCE:
        raise BoomdError(f"{onnx_path}: the ONNX graph differs from the numpy runtime by {diff:.2e} (> {ONNX_TOLERANCE:g})")
    return {"onnx": str(onnx_path), "onnx_max_abs_diff": diff, "note": ""}
