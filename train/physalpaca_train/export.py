"""The weights file of docs/weights.md (format version 1): writer and reader.

One safetensors file: the tensors below, all F32, and one metadata key
``physalpaca`` whose value is a JSON object with exactly ``METADATA_KEYS``,
plus ``OPTIONAL_METADATA_KEYS`` for a model trained by more than one process.
The writer refuses a model that is non-finite or whose covariances are not
symmetric positive definite *after* rounding to float32, so that it never
writes a file the Rust loader would refuse.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from typing import Dict

import numpy as np
import torch
from safetensors import safe_open
from safetensors.numpy import save_file

from .config import TrainConfig
from .model import PhysModel
from .variants import N_PHI, n_params

FORMAT_VERSION = 1
METADATA_KEY = "physalpaca"
LAYER_SIZES = [5, 64, 64, 4 * N_PHI]
METADATA_KEYS = (
    "format_version", "variant", "dt", "m_c", "g", "l_est", "layer_sizes", "n_phi", "activation",
    "input_scaling", "nominal_prior", "training_ranges", "scenario", "noise_std", "lambda_param",
    "lambda_orth", "iters", "seed", "command",
)
#: Written only by data-parallel training (world_size > 1), integers >= 1.
OPTIONAL_COUNT_KEYS = ("world_size", "effective_batch_tasks")
#: Written only by a recipe that leaves the defaults: ``noise_model`` and
#: ``scale_prior`` (the meta-loss's likelihood, the estimator's default noise
#: model) and ``task_options`` (the task-distribution fields of TASK_OPTIONS
#: that differ from TrainConfig's defaults).
OPTIONAL_RECIPE_KEYS = ("noise_model", "scale_prior", "task_options")
#: Written after training, each the estimator's default (docs/weights.md):
#: ``noise_shape`` by ``physalpaca-train noise-shape`` (the fitted
#: state-dependent noise), ``physical_floor`` by ``physalpaca-train
#: physical-floor`` (the fitted systematic error of the physical read-out),
#: ``run_noise_model`` by ``physalpaca-train noise-form`` (how a learned
#: noise scale runs: the trained conjugate form or plugged in).
OPTIONAL_FITTED_KEYS = ("noise_shape", "physical_floor", "run_noise_model")
OPTIONAL_METADATA_KEYS = OPTIONAL_COUNT_KEYS + OPTIONAL_RECIPE_KEYS + OPTIONAL_FITTED_KEYS
#: TrainConfig fields recorded under ``task_options`` when not the default.
TASK_OPTIONS = ("horizon", "max_context", "noise_std_range", "friction_zero_prob", "initial_speed",
                "initial_speed_share", "force_amplitude_range")


class WeightsError(ValueError):
    """A model that cannot be written, or a file that does not match docs/weights.md."""


def expected_shapes(variant: str, n_phi: int = N_PHI, hidden: int = 64) -> Dict[str, tuple]:
    """Tensor name → shape for ``variant``."""
    p = n_params(variant, n_phi)
    shapes = {
        "layers.0.weight": (hidden, 5), "layers.0.bias": (hidden,),
        "layers.1.weight": (hidden, hidden), "layers.1.bias": (hidden,),
        "layers.2.weight": (4 * n_phi, hidden), "layers.2.bias": (4 * n_phi,),
        "input_mean": (5,), "input_std": (5,),
        "prior_mean": (p,), "prior_cov": (p, p), "noise_cov": (4, 4),
    }
    if variant == "residual":
        shapes["theta_guess"] = (2,)
    return shapes


def metadata(model: PhysModel) -> dict:
    """The JSON object stored under the ``physalpaca`` key."""
    c = model.cfg
    nom_mean = model.nominal_mean.cpu().numpy()
    nom_cov = model.nominal_cov.cpu().numpy()
    meta = {
        "format_version": FORMAT_VERSION,
        "variant": c.variant,
        "dt": float(c.dt),
        "m_c": float(c.m_c),
        "g": float(c.g),
        "l_est": float(c.l_est),
        "layer_sizes": [5, c.hidden, c.hidden, 4 * c.n_phi],
        "n_phi": int(c.n_phi),
        "activation": c.activation,
        "input_scaling": "standardize",
        "nominal_prior": {"mean": [float(x) for x in nom_mean], "cov": [[float(x) for x in r] for r in nom_cov]},
        "training_ranges": {
            "pole_mass": list(map(float, c.mass_range)),
            "pole_length": list(map(float, c.length_range)),
            "cart_friction": list(map(float, c.cart_friction_range)),
            "pivot_damping": list(map(float, c.pivot_damping_range)),
        },
        "scenario": c.scenario,
        "noise_std": float(c.recorded_noise_std),
        "lambda_param": float(c.lambda_param),
        "lambda_orth": float(c.lambda_orth),
        "iters": int(c.iters),
        "seed": int(c.seed),
        "command": c.command,
    }
    if c.world_size > 1:
        meta["world_size"] = int(c.world_size)
        meta["effective_batch_tasks"] = int(c.effective_batch_tasks)
    if c.noise_model != "known":
        meta["noise_model"] = c.noise_model
        meta["scale_prior"] = {"shape": float(c.scale_shape), "rate": float(c.scale_rate),
                               "discount": float(c.scale_discount)}
    defaults = TrainConfig(variant=c.variant, scenario=c.scenario)
    options = {k: getattr(c, k) for k in TASK_OPTIONS if getattr(c, k) != getattr(defaults, k)}
    if options:
        meta["task_options"] = {k: (list(map(float, v)) if isinstance(v, tuple) else v) for k, v in options.items()}
    return meta


def _spd(name: str, a: np.ndarray) -> None:
    if not np.array_equal(a, a.T):
        raise WeightsError(f"{name} is not symmetric")
    try:
        np.linalg.cholesky(a.astype(np.float64))
        np.linalg.cholesky(a)  # float32 too: what an f32 build factors
    except np.linalg.LinAlgError:
        raise WeightsError(f"{name} is not positive definite in float32") from None


def tensors(model: PhysModel) -> Dict[str, np.ndarray]:
    """The file's tensors (float32, C-contiguous), checked."""
    with torch.no_grad():
        mean, cov = model.prior()
        noise = model.noise_cov()
        out = {}
        for k, layer in enumerate(model.layers):
            out[f"layers.{k}.weight"] = layer.weight
            out[f"layers.{k}.bias"] = layer.bias
        out["input_mean"] = model.input_mean
        out["input_std"] = model.input_std
        out["prior_mean"] = mean
        out["prior_cov"] = 0.5 * (cov + cov.T)
        out["noise_cov"] = 0.5 * (noise + noise.T)
        if model.cfg.variant == "residual":
            out["theta_guess"] = model.theta_guess
    arrays = {k: np.ascontiguousarray(v.detach().cpu().numpy().astype(np.float32)) for k, v in out.items()}
    shapes = expected_shapes(model.cfg.variant, model.cfg.n_phi, model.cfg.hidden)
    for name, a in arrays.items():
        if a.shape != shapes[name]:
            raise WeightsError(f"{name} has shape {a.shape}, expected {shapes[name]}")
        if not np.all(np.isfinite(a)):
            raise WeightsError(f"{name} is not finite")
    if not np.all(arrays["input_std"] > 0):
        raise WeightsError("input_std must be > 0")
    _spd("prior_cov", arrays["prior_cov"])
    _spd("noise_cov", arrays["noise_cov"])
    return arrays


def save(model: PhysModel, path) -> None:
    """Writes ``model`` to ``path`` (atomically: nothing is left on failure)."""
    c = model.cfg
    if [5, c.hidden, c.hidden, 4 * c.n_phi] != LAYER_SIZES or c.n_phi != N_PHI:
        raise WeightsError(f"layer sizes must be {LAYER_SIZES} with n_phi = {N_PHI} (docs/weights.md)")
    write_file(tensors(model), metadata(model), path)


def write_file(arrays: Dict[str, np.ndarray], meta: dict, path) -> None:
    """Writes tensors ``arrays`` and the metadata object ``meta`` to ``path``
    (atomically: nothing is left on failure)."""
    for key, value in meta.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise WeightsError(f"metadata {key} is not finite")
    text = json.dumps(meta, allow_nan=False, separators=(",", ":"))
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    # Not *.safetensors: a concurrent build.rs globbing weights/ must not see it.
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".part", dir=folder)
    os.close(fd)
    try:
        save_file(arrays, tmp, metadata={METADATA_KEY: text})
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def restamp(path, out: str | None = None) -> None:
    """Rewrites a file's metadata from its recorded ``command`` with this
    version's keys, the tensors unchanged: for a file written by an export
    that did not yet record the optional recipe keys. The result is the file
    this version writes for that command. ``out`` replaces the command's
    ``--out`` (for a file shipped under another name; the path is not part of
    the training)."""
    import shlex

    from .cli import config_from_command

    meta = read_metadata(path)
    command = meta["command"]
    if out is not None:
        words = shlex.split(command)
        words[words.index("--out") + 1] = out
        command = shlex.join(words)
    model = load(path)
    model.cfg = config_from_command(command, world_size=meta.get("world_size", 1))
    fresh = metadata(model)
    # What was fitted after training is not part of the recipe: it stays.
    fresh.update({k: meta[k] for k in OPTIONAL_FITTED_KEYS if k in meta})
    write_file(tensors(model), fresh, path)


def write_fitted(path, key: str, value: dict, out=None) -> None:
    """Writes ``value`` as the fitted metadata key ``key`` (one of
    ``OPTIONAL_FITTED_KEYS``) of ``path`` (or of a copy at ``out``), the
    tensors and every other key unchanged."""
    if key not in OPTIONAL_FITTED_KEYS:
        raise WeightsError(f"key must be one of {OPTIONAL_FITTED_KEYS}, got {key!r}")
    meta = read_metadata(path)
    with safe_open(os.fspath(path), framework="np") as f:
        arrays = {k: f.get_tensor(k) for k in f.keys()}
    meta[key] = value
    write_file(arrays, meta, path if out is None else out)


def read_metadata(path) -> dict:
    """The ``physalpaca`` JSON object of a weights file."""
    with safe_open(os.fspath(path), framework="np") as f:
        meta = f.metadata() or {}
    if set(meta) != {METADATA_KEY}:
        raise WeightsError(f"metadata must hold exactly the key {METADATA_KEY!r}, found {sorted(meta)}")
    obj = json.loads(meta[METADATA_KEY])
    missing, extra = set(METADATA_KEYS) - set(obj), set(obj) - set(METADATA_KEYS) - set(OPTIONAL_METADATA_KEYS)
    if missing or extra:
        raise WeightsError(f"metadata keys: missing {sorted(missing)}, unknown {sorted(extra)}")
    for key in OPTIONAL_COUNT_KEYS:
        value = obj.get(key, 1)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise WeightsError(f"metadata {key} must be an integer >= 1, got {value!r}")
    model = obj.get("noise_model", "known")
    if model not in ("known", "scaled") or (model == "scaled") != ("scale_prior" in obj):
        raise WeightsError(f"metadata noise_model {model!r} must be known or scaled, with scale_prior exactly "
                           "when scaled")
    if "scale_prior" in obj and sorted(obj["scale_prior"]) != ["discount", "rate", "shape"]:
        raise WeightsError(f"metadata scale_prior must be {{shape, rate, discount}}, got {obj['scale_prior']!r}")
    if "run_noise_model" in obj and (model != "scaled" or obj["run_noise_model"].get("model") not in ("scaled", "plugin")):
        raise WeightsError(f"metadata run_noise_model must be {{model: scaled or plugin, ...}} on a file trained with "
                           f"noise_model scaled, got {obj['run_noise_model']!r} on {model!r}")
    unknown = set(obj.get("task_options", {})) - set(TASK_OPTIONS)
    if unknown:
        raise WeightsError(f"metadata task_options: unknown {sorted(unknown)}")
    if obj["format_version"] != FORMAT_VERSION:
        raise WeightsError(f"format_version {obj['format_version']} is not {FORMAT_VERSION}")
    return obj


def config_from_metadata(meta: dict) -> TrainConfig:
    """The training config a file records (fields it does not record keep their defaults)."""
    r = meta["training_ranges"]
    sizes = meta["layer_sizes"]
    world_size = meta.get("world_size", 1)
    batch = {"batch_tasks": meta["effective_batch_tasks"] // world_size} if "effective_batch_tasks" in meta else {}
    return TrainConfig(
        variant=meta["variant"], scenario=meta["scenario"], iters=meta["iters"], seed=meta["seed"],
        hidden=sizes[1], n_phi=meta["n_phi"], activation=meta["activation"],
        lambda_param=meta["lambda_param"], lambda_orth=meta["lambda_orth"],
        mass_range=tuple(r["pole_mass"]), length_range=tuple(r["pole_length"]),
        cart_friction_range=tuple(r["cart_friction"]), pivot_damping_range=tuple(r["pivot_damping"]),
        # With a σ range the recorded noise_std is its top, not a setting.
        noise_std=None if "noise_std_range" in meta.get("task_options", {}) else meta["noise_std"], dt=meta["dt"], m_c=meta["m_c"], g=meta["g"], l_est=meta["l_est"],
        command=meta["command"], world_size=world_size, **batch, **recipe_from_metadata(meta),
    )


def recipe_from_metadata(meta: dict) -> dict:
    """The TrainConfig fields of the optional recipe keys (none: the defaults)."""
    out = {}
    if "noise_model" in meta:
        out["noise_model"] = meta["noise_model"]
        prior = meta.get("scale_prior", {})
        out.update({f"scale_{k}": prior[k] for k in ("shape", "rate", "discount") if k in prior})
    for k, v in meta.get("task_options", {}).items():
        out[k] = tuple(v) if isinstance(v, list) else v
    return out


def load(path, device: str = "cpu") -> PhysModel:
    """Reads a weights file back into a :class:`PhysModel` (prior and noise verbatim)."""
    meta = read_metadata(path)
    if meta["layer_sizes"] != LAYER_SIZES or meta["n_phi"] != N_PHI or meta["input_scaling"] != "standardize":
        raise WeightsError("layer_sizes, n_phi or input_scaling do not match docs/weights.md")
    cfg = config_from_metadata(meta)
    with safe_open(os.fspath(path), framework="np") as f:
        arrays = {k: f.get_tensor(k) for k in f.keys()}
    shapes = expected_shapes(cfg.variant, cfg.n_phi, cfg.hidden)
    if set(arrays) != set(shapes):
        raise WeightsError(f"tensors: missing {sorted(set(shapes) - set(arrays))}, "
                           f"unknown {sorted(set(arrays) - set(shapes))}")
    for name, a in arrays.items():
        if a.dtype != np.float32 or a.shape != shapes[name]:
            raise WeightsError(f"{name}: {a.dtype} {a.shape}, expected float32 {shapes[name]}")
        if not np.all(np.isfinite(a)):
            raise WeightsError(f"{name} is not finite")
    model = PhysModel(cfg, arrays["input_mean"], arrays["input_std"])
    # The file's float32 weights evaluated in float64, as the Rust f64 build
    # does: parity checks against Rust then agree to ~1e-15, not to f32.
    model.layers.double()
    with torch.no_grad():
        for k, layer in enumerate(model.layers):
            layer.weight.copy_(torch.from_numpy(arrays[f"layers.{k}.weight"].astype(np.float64)))
            layer.bias.copy_(torch.from_numpy(arrays[f"layers.{k}.bias"].astype(np.float64)))
        if cfg.variant == "residual":
            model.theta_guess.copy_(torch.from_numpy(arrays["theta_guess"].astype(np.float64)))
    to64 = lambda a: torch.from_numpy(a.astype(np.float64))  # noqa: E731
    model.set_frozen(to64(arrays["prior_mean"]), to64(arrays["prior_cov"]), to64(arrays["noise_cov"]))
    if cfg.adaptive:
        # The θ_nom block is the physical prior (docs/weights.md); use the file's values.
        model.nominal_mean.copy_(model.frozen_prior_mean[:2])
        model.nominal_cov.copy_(model.frozen_prior_cov[:2, :2])
    return model.to(device)
