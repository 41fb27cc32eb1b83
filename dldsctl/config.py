"""Run configuration: the keys of DESIGN.md, their defaults, and typed `--set key=value`."""

from __future__ import annotations

from typing import Any

from dldsctl.errors import UsageError

#: Keys every algorithm takes, with the paper's Appendix C values as defaults.
BASE_DEFAULTS: dict[str, Any] = {
    "batch_size": 5000,  # env steps per PPO iteration
    "learning_rate": 3e-4,
    "lds_learning_rate": 1e-3,  # parameter group 'lds' (Appendix C)
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip": 0.1,
    "epochs": 10,
    "minibatches": 32,
    "max_grad_norm": 0.5,
    "entropy_coef": 0.0,
    "value_coef": 0.5,
    "normalize_obs": True,
    "hidden_sizes": [64, 64],
    "init_log_std": 0.0,
    "num_envs": 10,
    "episode_length": 100,
    "eval_every": 5,  # iterations; 0 disables evaluation
    "eval_episodes": 10,
    # credit of a k-step decision's actions: "step" (each applied action its own per-env-step
    # GAE advantage) or "decision" (Algorithm 2 as written: one advantage from GAE over
    # decisions for all k actions); no difference for k = 1
    "credit": "step",
    # the PPO minibatch step as one torch.compile graph (dldsctl/compiled.py): ~4x faster
    # updates after a one-off compile in every run process; float rounding differs from eager
    "compile": False,
}

CREDIT_CHOICES = ("decision", "step")

#: Keys added after runs were first stored, with the value that reproduces those older runs
#: (a policy option only for the algorithms that take it).
ADDED_KEYS: dict[str, Any] = {
    "credit": "decision",
    "exploration": "independent",
    "compile": False,
}


def with_added_keys(stored: dict[str, Any]) -> dict[str, Any]:
    """A stored config.yaml, completed with the keys it predates (``ADDED_KEYS``)."""
    from dldsctl.algos import REGISTRY

    algo = stored.get("algo")
    takes = defaults_for(algo) if algo in REGISTRY else BASE_DEFAULTS
    added = {k: v for k, v in ADDED_KEYS.items() if k not in stored and k in takes}
    return {**stored, **added}


def parse_value(key: str, text: str, default: Any) -> Any:
    """Parse ``text`` as the type of ``default``; UsageError naming the key otherwise."""
    try:
        if isinstance(default, bool):
            low = text.strip().lower()
            if low in ("true", "1", "yes", "on"):
                return True
            if low in ("false", "0", "no", "off"):
                return False
            raise ValueError(text)
        if isinstance(default, int):
            return int(text)
        if isinstance(default, float):
            return float(text)
        if isinstance(default, list):
            items = [s for s in text.replace("[", "").replace("]", "").split(",") if s.strip()]
            return [int(s) for s in items]
    except ValueError:
        kind = (
            "a list of integers like 64,64" if isinstance(default, list) else type(default).__name__
        )
        raise UsageError(f"--set {key}={text}: expected {kind}") from None
    return text


def parse_overrides(pairs: list[str], defaults: dict[str, Any], algo: str) -> dict[str, Any]:
    """``["k=v", …]`` → typed overrides, checked against ``defaults`` (base + the algo's)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise UsageError(f"--set expects key=value, got '{pair}'")
        key, text = (s.strip() for s in pair.split("=", 1))
        if key not in defaults:
            from dldsctl.algos import POLICY_OPTION_KEYS

            if key in POLICY_OPTION_KEYS:
                raise UsageError(f"--set {key}: option does not apply to algorithm '{algo}'")
            raise UsageError(
                f"--set: unknown key '{key}'; valid keys: {', '.join(sorted(defaults))}"
            )
        out[key] = parse_value(key, text, defaults[key])
    return out


def format_value(value: Any) -> str:
    """How a value appears in a variant's directory name."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return ",".join(str(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def variant_name(algo: str, overrides: dict[str, Any], defaults: dict[str, Any]) -> str:
    """Algorithm followed by its non-default overrides, sorted: e.g. ``dlds_units=5``."""
    parts = [algo] + [
        f"{k}={format_value(v)}" for k, v in sorted(overrides.items()) if v != defaults.get(k)
    ]
    return "_".join(parts)


#: Budget of `dldsctl run` when --steps is not given: a few minutes on 2 cores.
DEFAULT_STEPS = 50_000
#: Metaworld refuses to step past 500 steps per episode.
MAX_EPISODE_LENGTH = 500


def defaults_for(algo: str) -> dict[str, Any]:
    """Every settable key of ``algo`` with its default: the base keys plus its policy options."""
    from dldsctl.algos import get_algorithm

    return {**BASE_DEFAULTS, **get_algorithm(algo).options}


def resolve_config(
    algo: str,
    task: str,
    seed: int,
    steps: int,
    overrides: dict[str, Any],
    experiment: str = "default",
    device: str = "cpu",
) -> dict[str, Any]:
    """The fully resolved run specification, as written to config.yaml."""
    from dldsctl.algos import validate_options
    from dldsctl.compiled import compiler_available
    from dldsctl.envs import resolve_task

    if steps <= 0:
        raise UsageError(f"--steps must be positive, got {steps}")
    t = resolve_task(task)
    defaults = defaults_for(algo)
    cfg: dict[str, Any] = {
        "algo": algo,
        "task": t.name,
        "task_requested": t.requested,
        "seed": seed,
        "total_steps": steps,
        "experiment": experiment,
        "variant": variant_name(algo, overrides, defaults),
        "device": device,
        **defaults,
        **overrides,
    }
    for key in ("batch_size", "num_envs", "episode_length", "epochs", "minibatches"):
        if cfg[key] < 1:
            raise UsageError(f"{key} must be at least 1, got {cfg[key]}")
    if cfg["episode_length"] > MAX_EPISODE_LENGTH:
        raise UsageError(f"episode_length must be at most {MAX_EPISODE_LENGTH} (Metaworld's limit)")
    for key in ("eval_every", "eval_episodes"):
        if cfg[key] < 0:
            raise UsageError(f"{key} must be non-negative, got {cfg[key]}")
    if cfg["credit"] not in CREDIT_CHOICES:
        raise UsageError(f"credit must be one of {', '.join(CREDIT_CHOICES)}, got {cfg['credit']}")
    if cfg["compile"] and not compiler_available():
        raise UsageError(
            "compile=true needs a C++ compiler (g++ or c++) on PATH and Python's C headers "
            "(Python.h) for torch.compile"
        )
    validate_options(cfg)
    return cfg
