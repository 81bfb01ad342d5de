"""The exported policy at run time: one `.npz` file, run with numpy alone (no torch on the machine).

File format (`boomd-policy/1`, written by `learn.export.export_run`, read here with
`allow_pickle=False`): arrays `W0, b0, W1, b1, …` of the deterministic actor and one 0-d unicode
array `metadata` holding a JSON object (format, observation layout, action scale, boom
fingerprint, activation, layer shapes, algorithm, seed, iterations, source revision, evaluation
figures). The actor is h = obs; h = act(W h + b) for every layer but the last;
a = tanh(W_last h + b_last) ∈ [−1, 1]^8; rates = a · action_scale.

A policy is refused — with a message that says which — when its boom fingerprint differs from
the model the daemon runs, or its observation layout differs from the configured one: either
would aim the boom with a network trained for another boom or fed other numbers.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from boomd.controllers.base import Controller, register
from boomd.errors import BoomdError, ValidationError
from boomd.model import BoomModel
from boomd.task import CONTROL_HZ, ObservationLayout, face_plane_x_mm, seek_start_tip_x_mm
from boomd.validate import cut, shown

FORMAT = "boomd-policy/1"
ACTIVATIONS = ("relu", "tanh", "elu")
# The shipped policy; `policy:default` names it. It is package data (boomd/data/policies/, so a
# plain `pip install .` carries it); the repository's policies/ holds a symlink to that one copy.
MAX_POLICY_BYTES = 64 * 1024 ** 2  # file and unpacked arrays; the shipped policy is 0.3 MB
DEFAULT_POLICY_NAME = "bptt-dh-preview-hil-v8.npz"
POLICY_DIR_ENV = "BOOMD_POLICY_DIR"
_LAYER_KEY = re.compile(r"^([Wb])(\d+)$")


def _relu(x):
    return np.maximum(x, 0.0, out=x)


def _elu(x):
    return np.where(x > 0.0, x, np.expm1(np.minimum(x, 0.0)))


_ACT = {"relu": _relu, "tanh": np.tanh, "elu": _elu}


def read_layers(arrays, source: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W, b) pairs from a mapping of arrays `W0, b0, …`; every problem names the file and key."""
    keys = [k for k in arrays if _LAYER_KEY.match(k)]
    n = len([k for k in keys if k[0] == "W"])
    if n == 0:
        raise ValidationError(source, "no layer weights (expected arrays W0, b0, W1, b1, …)")
    layers = []
    prev_out = None
    for i in range(n):
        for key in (f"W{i}", f"b{i}"):
            if key not in arrays:
                raise ValidationError(source, f"missing array {key} (layers must be numbered 0…{n - 1})")
        w, b = np.asarray(arrays[f"W{i}"]), np.asarray(arrays[f"b{i}"])
        if w.ndim != 2 or b.shape != (w.shape[0],):
            raise ValidationError(f"{source}: W{i}/b{i}", f"shapes {w.shape} and {b.shape} are not (out, in) and (out,)")
        if prev_out is not None and w.shape[1] != prev_out:
            raise ValidationError(f"{source}: W{i}", f"takes {w.shape[1]} inputs but layer {i - 1} gives {prev_out}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ValidationError(f"{source}: W{i}/b{i}", "contains non-finite values")
        layers.append((w, b))
        prev_out = w.shape[0]
    if len(keys) != 2 * n:
        raise ValidationError(source, f"unexpected layer arrays {sorted(set(keys) - {f'{c}{i}' for i in range(n) for c in 'Wb'})}")
    return layers


def weights_digest(layers) -> str:
    """sha256 over the weights alone (shapes and float32 values): equal for re-exports of one actor."""
    h = hashlib.sha256()
    for w, b in layers:
        for a in (w, b):
            a = np.ascontiguousarray(a, dtype=np.float32)
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()


@dataclass
class Policy:
    """A deterministic actor: `act(obs)` → normalised action in [−1, 1]; `rates(obs)` → joint rates."""

    layers: list[tuple[np.ndarray, np.ndarray]]
    activation: str
    layout: ObservationLayout
    action_scale: np.ndarray
    metadata: dict = field(default_factory=dict)
    sha256: str = ""
    path: str = ""

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValidationError(f"{self.path or 'policy'}: activation", f"{self.activation!r} is not one of {', '.join(ACTIVATIONS)}")
        # Transposed float32 copies: one observation is then a chain of small vector-matrix products.
        self._wt = [np.ascontiguousarray(np.asarray(w, np.float32).T) for w, _ in self.layers]
        self._b = [np.ascontiguousarray(np.asarray(b, np.float32)) for _, b in self.layers]
        self._act = _ACT[self.activation]
        self.weights_sha256 = weights_digest(self.layers)

    @property
    def obs_dim(self) -> int:
        return int(self.layers[0][0].shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.layers[-1][0].shape[0])

    def act(self, obs) -> np.ndarray:
        """Normalised action(s) for one observation (dim,) or a batch (..., dim); float32 inside."""
        h = np.asarray(obs, dtype=np.float32)
        last = len(self._wt) - 1
        for i, (wt, b) in enumerate(zip(self._wt, self._b)):
            h = h @ wt
            h += b
            h = np.tanh(h, out=h) if i == last else self._act(h)
        return h

    def rates(self, obs) -> np.ndarray:
        return self.act(obs).astype(float) * self.action_scale


def packaged_policy_dir() -> Path:
    """The policies installed with the package (package data), the shipped one among them."""
    return Path(str(resources.files("boomd") / "data" / "policies"))


def policy_dirs() -> list[Path]:
    """Where `policy:default` and bare file names are looked for, first match wins: $BOOMD_POLICY_DIR,
    the package's own policies, the repository's policies/ next to the package, ./policies."""
    dirs = []
    if os.environ.get(POLICY_DIR_ENV):
        dirs.append(Path(os.environ[POLICY_DIR_ENV]))
    dirs.append(packaged_policy_dir())
    dirs.append(Path(__file__).resolve().parent.parent / "policies")
    dirs.append(Path.cwd() / "policies")
    unique = []
    for d in dirs:
        if d.resolve() not in [u.resolve() for u in unique]:
            unique.append(d)
    return unique


def resolve_policy_path(spec: str) -> Path:
    """`default` → the shipped file; an existing path as is; else a name inside the policy dirs."""
    name = DEFAULT_POLICY_NAME if spec in ("", "default") else spec
    path = Path(name).expanduser()
    if path.is_file():
        return path
    if not path.is_absolute():
        for d in policy_dirs():
            if (d / name).is_file():
                return d / name
    where = ", ".join(str(d) for d in policy_dirs())
    what = f"the default policy {DEFAULT_POLICY_NAME}" if name == DEFAULT_POLICY_NAME else f"policy file {name}"
    raise BoomdError(f"{what} not found (looked in the current directory and {where})")


def read_policy_file(path) -> tuple[list[tuple[np.ndarray, np.ndarray]], dict, str]:
    """Layers, metadata and the file's sha256; the file is opened without pickle."""
    path = Path(path)
    source = cut(str(path))
    try:
        size = path.stat().st_size
        if size > MAX_POLICY_BYTES:
            raise ValidationError(source, f"policy file is larger than {MAX_POLICY_BYTES // 1024 ** 2} MiB ({size:,} bytes)")
        raw = path.read_bytes()
    except OSError as exc:
        raise BoomdError(f"cannot read policy file {source}: {exc.strerror or exc}") from None
    try:
        import io
        import zipfile

        with zipfile.ZipFile(io.BytesIO(raw)) as archive:  # sizes from the zip directory, before unpacking
            unpacked = sum(info.file_size for info in archive.infolist())
        if unpacked > MAX_POLICY_BYTES:
            raise ValidationError(source, f"policy file unpacks to more than {MAX_POLICY_BYTES // 1024 ** 2} MiB "
                                          f"({unpacked:,} bytes)")
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except ValidationError:
        raise
    except Exception as exc:  # a truncated or foreign file: zipfile / ValueError / OSError
        raise ValidationError(source, f"not a boomd policy file (.npz without pickle): {cut(str(exc))}") from None
    if "metadata" not in arrays:
        raise ValidationError(source, "no 'metadata' entry")
    try:
        metadata = json.loads(str(arrays.pop("metadata")))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise ValidationError(f"{source}: metadata", f"not JSON (or nested too deep): {cut(str(exc))}") from None
    if not isinstance(metadata, dict):
        raise ValidationError(f"{source}: metadata", "expected a JSON object")
    if metadata.get("format") != FORMAT:
        raise ValidationError(f"{source}: metadata.format", f"{shown(metadata.get('format'))} is not {FORMAT!r}")
    return read_layers(arrays, source), metadata, hashlib.sha256(raw).hexdigest()


def load_policy(path, model: BoomModel, layout: ObservationLayout | None = None,
                control_hz: float | None = None) -> Policy:
    """Load and check a policy file against the boom model (and the configured observation layout
    and control rate: a policy acts on what one control period does, so it runs at the rate it
    was trained at or not at all).

    Raises a `ValidationError` naming the file and what differs: the boom fingerprint, the
    observation layout (representation, scaling, dimension), the action scale or the layer shapes.
    """
    path = Path(path)
    layers, meta, sha = read_policy_file(path)
    source = str(path)
    for key in ("boom_fingerprint", "observation", "action_scale", "activation"):
        if key not in meta:
            raise ValidationError(f"{source}: metadata", f"missing {key!r}")
    if meta["boom_fingerprint"] != model.fingerprint:
        raise ValidationError(
            f"{source}: boom fingerprint",
            f"the policy was trained for boom {meta['boom_fingerprint']} but the model {model.source or model.name} "
            f"has fingerprint {model.fingerprint}; retrain or export for this boom",
        )
    try:
        file_layout = ObservationLayout.from_dict(meta["observation"])
    except (KeyError, TypeError) as exc:
        raise ValidationError(f"{source}: metadata.observation", f"incomplete: {exc}") from None
    names = meta["observation"].get("names")
    if names is not None and list(names) != file_layout.names():
        raise ValidationError(f"{source}: observation layout", "its observation names differ from this version's "
                              f"{file_layout.representation}/{file_layout.scaling} layout")
    if layout is not None and (layout.representation, layout.scaling) != (file_layout.representation, file_layout.scaling):
        raise ValidationError(
            f"{source}: observation layout",
            f"the policy expects {file_layout.representation}/{file_layout.scaling} but the configuration says "
            f"{layout.representation}/{layout.scaling}",
        )
    if layers[0][0].shape[1] != file_layout.dim:
        raise ValidationError(f"{source}: observation layout", f"W0 takes {layers[0][0].shape[1]} inputs but the "
                              f"{file_layout.representation}/{file_layout.scaling} observation has {file_layout.dim}")
    if layers[-1][0].shape[0] != model.n_joints:
        raise ValidationError(f"{source}: W{len(layers) - 1}", f"gives {layers[-1][0].shape[0]} actions, the boom has {model.n_joints} joints")
    recorded = meta.get("control_hz")
    if control_hz is not None:
        if not isinstance(recorded, (int, float)) or isinstance(recorded, bool):
            raise ValidationError(f"{source}: metadata.control_hz", "the policy records no control rate; it cannot be "
                                  "checked against timing.rate_hz (re-export it with the rate it was trained at)")
        if abs(float(recorded) - float(control_hz)) > 1e-9 * float(control_hz):
            raise ValidationError(f"{source}: control rate", f"the policy was trained at {float(recorded):g} Hz but "
                                  f"timing.rate_hz is {float(control_hz):g} Hz; run it at {float(recorded):g} Hz or "
                                  "retrain it at this rate")
    scale = np.asarray(meta["action_scale"], dtype=float)
    if scale.shape != model.a_max.shape or not np.allclose(scale, model.a_max, rtol=1e-9, atol=0.0):
        raise ValidationError(f"{source}: action scale", f"{scale.tolist()} differs from the model's a_max {model.a_max.tolist()}")
    return Policy(layers, str(meta["activation"]), file_layout, scale, meta, sha, source)


def trained_slew(meta: dict) -> str | None:
    """The limit layer's slew mode (`limits.slew`) a policy was trained behind, from its metadata; None where
    it ran behind none (the RL trainers)."""
    slew = meta.get("limits_slew")  # learn.bptt records it
    if "limits_slew" not in meta and meta.get("algo") == "bptt" and (meta.get("config") or {}).get("limit_layer", True):
        # exported before policies recorded it (v7 and earlier): the only slew the layer had then
        from boomd.config import CONFIG_CHANGES

        slew = CONFIG_CHANGES[3]["implied"]["limits.slew"]
    return slew


@register("policy", prefix=True)
class PolicyController(Controller):
    """`policy:PATH` (or `policy:default`): the exported network, one forward pass per cycle."""

    name = "policy"

    def __init__(self, model: BoomModel, spec: str = "default", layout: ObservationLayout | None = None,
                 control_hz: float = CONTROL_HZ):
        super().__init__(model)
        self.spec = spec or "default"
        self.policy = load_policy(resolve_policy_path(self.spec), model, layout, control_hz)
        self.layout = self.policy.layout
        self.name = f"policy:{self.spec}"
        self.face_x_mm: float | None = None
        self._face_hole = None

    def reset(self, q, hole) -> None:
        """The seek's face plane, from where it began (for a policy that sees its gap to the face); a
        start posture not known (no feedback yet) leaves the collar's plane."""
        collar_x = float(hole.collar_mm[0])
        self.face_x_mm = float(face_plane_x_mm(collar_x, seek_start_tip_x_mm(self.model, q, unknown=collar_x)))
        self._face_hole = hole

    def command(self, q, hole, pose=None, previous=None):
        if self.layout.face_gap and self._face_hole is not hole:  # commanded without reset() for this hole: it starts here
            self.reset(q, hole)
        obs = self.layout.build(self.model, np.asarray(q, dtype=float), hole.collar_mm, hole.toe_mm, pose=pose,
                                previous=previous, face_x_mm=self.face_x_mm)
        return self.policy.rates(obs)

    def trained_behind(self) -> dict:
        slew = trained_slew(self.policy.metadata)
        return {"slew": slew} if slew is not None else {}

    def describe(self) -> dict:
        meta = self.policy.metadata
        return {
            "name": self.name, "path": self.policy.path, "sha256": self.policy.sha256,
            "weights_sha256": self.policy.weights_sha256, "algo": meta.get("algo"), "seed": meta.get("seed"),
            "iterations": meta.get("iterations"), "observation": self.layout.to_dict()["representation"],
            "scaling": self.layout.scaling, "source_revision": meta.get("source_revision"),
        }
