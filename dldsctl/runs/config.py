"""Run configuration: the keys, their defaults (Appendix C), typed `--set key=value`, and the
one check of a config that the command line, `run --from` and experiments.yaml share."""

from __future__ import annotations

import math
from typing import Any

from dldsctl.env.metaworld import resolve_task
from dldsctl.errors import UsageError
from dldsctl.lfd.demos import DEMO_GOAL_CHOICES
from dldsctl.runs.address import SEED_LIMIT, check_name
from dldsctl.toolchain import compiler_available
from dldsctl.training.algos import (
    POLICY_OPTION_KEYS,
    algorithms,
    get_algorithm,
    is_algorithm,
    validate_options,
)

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
    # samples per minibatch; when > 0 it replaces `minibatches` (garage's reading of Appendix
    # C's "PPO Mini-Batches 32", docs/ppo-fidelity.md)
    "minibatch_size": 0,
    # what minibatch_size counts: "env-steps" (applied actions, so a k-step minibatch holds
    # minibatch_size / k decisions and every algorithm makes the same Adam steps over the same
    # number of actions) or "decisions" (as runs stored before it did)
    "minibatch_unit": "env-steps",
    "max_grad_norm": 0.5,
    # "global": one gradient-norm clip over actor and critic (the NDP release); "per-network":
    # the critic's clipped apart, as with its own optimiser (garage, docs/ppo-fidelity.md)
    "grad_clip": "global",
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
    # the PPO minibatch step as one torch.compile graph (training/compiled.py): ~4x faster
    # updates after a one-off compile in every run process; float rounding differs from eager
    "compile": False,
    # the env step: "fast" (dldsctl/env/fast.py, the same numbers as stock Metaworld, faster)
    # or "stock" (Metaworld's own step)
    "env": "fast",
    # the goal protocol: "variations" (a goal variation of the task's 50 drawn at every reset)
    # or "fixed" (one variation, drawn from the run seed, for the whole run: Metaworld v2's
    # single-task protocol; docs/method.md, "Goal protocols")
    "goals": "variations",
    # learning from demonstration (docs/method.md, "Demo-seeded training"): the number of
    # expert demos the run records (0: none) or, with `run --demos FILE`, the file's episodes
    "demos": 0,
    "demo_file": "",  # content digest of a `run --demos FILE`, kept in the run as demos.npz
    # the goal variations of recorded demos: "spread" (cover the 50 variations) or "random"
    "demo_goals": "spread",
    "bc_epochs": 400,  # behaviour-cloning epochs over the demos before PPO
    "bc_shift": 0.05,  # metres: cloning moves each demo sample by up to this in x and y
    # policies cloned from different starts; the one that succeeds most in deterministic
    # selection episodes of their own goes on to PPO (training/selection.py)
    "bc_candidates": 4,
    "selection_episodes": 10,  # episodes each clone is scored on
    # whether those episodes sample the clone's actions (at demo_log_std), as training does,
    # instead of acting with the mean action
    "selection_noise": False,
    "demo_log_std": -5.0,  # log-std of the noise a demo-seeded policy starts with
    "demo_lr_scale": 0.01,  # factor on the actor's learning rates (net, units) with demos
    "demo_critic_lr_scale": 0.1,  # factor on the critic's learning rate with demos
    "critic_warmup": 2,  # first iterations of a demo-seeded run in which only the critic learns
    "demo_coef": 1.0,  # weight of the demo term in the actor loss at the first PPO update
    "demo_decay": 0.9,  # its factor per iteration (DAPG-style)
    "demo_shift": 0.0,  # metres: the demo term moves its samples by up to this in x and y
    # weight of the anchor term: the actor's means pulled towards those of the policy PPO
    # started from, at the states of each batch (a KL at the current noise; 0: off)
    "demo_anchor": 0.0,
    # a demo-seeded run's PPO update stops once a minibatch's approximate KL exceeds 1.5 times
    # this (a trust region, as DAPG's natural gradient has; 0: off)
    "demo_target_kl": 0.01,
    # what that stop ends: "update" (the whole update, as SB3's target_kl) or "actor" (the
    # actor's steps; the critic learns through the update's epochs)
    "demo_kl_stop": "update",
}

CREDIT_CHOICES = ("decision", "step")
#: What ``minibatch_size`` counts (``minibatch_unit``).
MINIBATCH_UNIT_CHOICES = ("env-steps", "decisions")
#: The goal protocols (``goals``).
GOAL_CHOICES = ("variations", "fixed")
ENV_CHOICES = ("fast", "stock")
#: What a demo-seeded run's KL stop ends (``demo_kl_stop``).
DEMO_KL_STOP_CHOICES = ("update", "actor")
GRAD_CLIP_CHOICES = ("global", "per-network")
#: Keys that change how a run is computed but not a number it gives (the fast env step equals
#: the stock one to the bit): they are stored, but neither name a run nor tell two runs apart.
EXECUTION_KEYS = ("env",)
#: Keys that act only in a demo-seeded run: without demos they change nothing, so they neither
#: name a run nor tell two runs apart (a run from scratch is the same run whatever they say).
DEMO_KEYS = (
    "demo_file",
    "demo_goals",
    "bc_epochs",
    "bc_shift",
    "bc_candidates",
    "selection_episodes",
    "selection_noise",
    "demo_log_std",
    "demo_lr_scale",
    "demo_critic_lr_scale",
    "critic_warmup",
    "demo_coef",
    "demo_decay",
    "demo_shift",
    "demo_anchor",
    "demo_target_kl",
    "demo_kl_stop",
)


def inert_keys(cfg: dict[str, Any]) -> set[str]:
    """The keys of a config (or of overrides over the defaults) that change no number it
    gives: ``EXECUTION_KEYS``; ``DEMO_KEYS`` without demos; ``minibatch_unit`` where
    minibatch_size is off or a decision is one action; ``init_noise`` without a shared offset
    (k = 1 or independent exploration) or with demos (they set the noise)."""
    inert = {*EXECUTION_KEYS, *(DEMO_KEYS if not cfg.get("demos") else ())}
    one_action = cfg.get("rollout", 1) == 1
    if not cfg.get("minibatch_size") or one_action:
        inert.add("minibatch_unit")
    if one_action or cfg.get("exploration") != "coherent" or cfg.get("demos"):
        inert.add("init_noise")
    return inert


#: What every config key means, one line each (``dldsctl list keys``; docs/store.md's table is
#: checked against it and the defaults by a test).
KEY_MEANINGS: dict[str, str] = {
    "batch_size": "env steps per PPO iteration (rounded up to whole episodes of every env)",
    "learning_rate": "Adam learning rate of the networks",
    "lds_learning_rate": "Adam learning rate of the global LDS units (Q, Λ)",
    "gamma": "discount per env step",
    "gae_lambda": "GAE trace decay per env step",
    "clip": "ε of PPO's clipped surrogate",
    "epochs": "passes over each iteration's batch",
    "minibatches": "minibatches per epoch (when minibatch_size is 0)",
    "minibatch_size": "samples per minibatch, replacing minibatches when > 0 (0: off)",
    "minibatch_unit": "what minibatch_size counts: env-steps (applied actions) or decisions",
    "max_grad_norm": "gradient-norm clip",
    "grad_clip": "global: one clip over actor and critic; per-network: the critic's apart",
    "entropy_coef": "weight of the entropy bonus",
    "value_coef": "weight of the value loss",
    "normalize_obs": "running mean/variance normalisation of observations (clipped to ±10)",
    "hidden_sizes": "hidden widths of the actor and critic MLPs",
    "init_log_std": "initial log of each action number's std (per-step and shared, init_noise)",
    "num_envs": "Metaworld envs stepped together",
    "episode_length": "env steps per episode (at most 500)",
    "eval_every": "iterations between deterministic evaluations (0: none)",
    "eval_episodes": "episodes of each deterministic evaluation",
    "credit": "step: a PPO term per applied action; decision: one per decision (Alg. 2)",
    "compile": "the PPO minibatch step as one torch.compile graph (needs a C++ toolchain)",
    "env": "fast: the env step of dldsctl/env/fast.py (stock's numbers, faster); stock",
    "goals": "variations: a goal variation drawn at every reset; fixed: one for the whole run",
    "demos": "expert demos that seed the run (units fitted, BC, demo term); 0: none",
    "demo_file": "digest of the `run --demos FILE` demos (the run keeps them as demos.npz)",
    "demo_goals": "spread: recorded demos cover the goal variations; random: drawn (with demos)",
    "bc_epochs": "behaviour-cloning epochs over the demos before PPO (with demos)",
    "bc_shift": "metres: cloning moves each demo sample's positions by up to this in x, y",
    "bc_candidates": "policies cloned; the best in its selection episodes goes on (with demos)",
    "selection_episodes": "episodes each cloned policy is scored on (with demos)",
    "selection_noise": "whether those episodes sample actions, as training does; else the mean",
    "demo_log_std": "log-std of the noise a demo-seeded policy starts with (with demos)",
    "demo_lr_scale": "factor on the actor's learning rates, net and units (with demos)",
    "demo_critic_lr_scale": "factor on the critic's learning rate (with demos)",
    "critic_warmup": "first iterations in which only the critic learns (with demos)",
    "demo_coef": "weight of the demo term in the actor loss at the first PPO update",
    "demo_decay": "factor of the demo term's weight per iteration (DAPG-style)",
    "demo_shift": "metres: the demo term moves each sample's positions by up to this in x, y",
    "demo_anchor": "weight of the pull of the actor's means to the policy PPO started from",
    "demo_target_kl": "with demos: an update stops at a minibatch KL above 1.5 × this (0: off)",
    "demo_kl_stop": "what that stop ends: update (all of it) or actor (the critic goes on)",
    "rollout": "k, the actions one decision applies",
    "exploration": "coherent: one noise offset per decision shared by its k steps; independent",
    "init_noise": "split: coherent noise starts at init_log_std's std, half of it shared; per-step",
    "units": "n, the global dLDS units (unit j = ⌊t/T · n⌋, Eq. 15)",
    "residual": "whether the policy adds a learned per-step residual",
    "dt": "Euler step of the LDS integration (Eq. 18-19)",
}

#: Keys added after runs were first stored, with the value that reproduces those older runs
#: (a policy option only for the algorithms that take it).
ADDED_KEYS: dict[str, Any] = {
    "credit": "decision",
    "exploration": "independent",
    "compile": False,
    "minibatch_size": 0,
    "minibatch_unit": "decisions",
    "init_noise": "per-step",
    "goals": "variations",
    "env": "stock",
    "grad_clip": "global",
    "demos": 0,
    "demo_file": "",
    "demo_goals": "random",
    "bc_epochs": 50,
    "bc_shift": 0.0,
    "bc_candidates": 1,
    "selection_episodes": 10,
    "selection_noise": False,
    "demo_log_std": -3.5,
    "demo_lr_scale": 0.1,
    "demo_critic_lr_scale": 0.1,
    "critic_warmup": 2,
    "demo_coef": 1.0,
    "demo_decay": 0.9,
    "demo_shift": 0.0,
    "demo_anchor": 0.0,
    "demo_target_kl": 0.01,
    "demo_kl_stop": "update",
}


#: Keys that stored configs may hold and dldsctl no longer reads (runs are CPU-only now).
REMOVED_KEYS = ("device",)


def with_added_keys(stored: dict[str, Any]) -> dict[str, Any]:
    """A stored config.yaml, completed with the keys it predates (``ADDED_KEYS``) and without
    those dldsctl no longer reads (``REMOVED_KEYS``)."""
    algo = stored.get("algo")
    takes = defaults_for(algo) if is_algorithm(algo) else BASE_DEFAULTS
    added = {k: v for k, v in ADDED_KEYS.items() if k not in stored and k in takes}
    kept = {k: v for k, v in stored.items() if k not in REMOVED_KEYS}
    return {**kept, **added}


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
    inert = inert_keys({**defaults, **overrides})
    parts = [algo] + [
        f"{k}={format_value(v)}"
        for k, v in sorted(overrides.items())
        if v != defaults.get(k) and k not in inert
    ]
    return "_".join(parts)


#: Limits that keep a run within what one machine trains (memory and time of an iteration).
MAX_LAYERS, MAX_WIDTH, MAX_BATCH = 8, 4096, 1_000_000

#: Budget of `dldsctl run` when --steps is not given: a few minutes on 2 cores.
DEFAULT_STEPS = 50_000
#: Metaworld refuses to step past 500 steps per episode.
MAX_EPISODE_LENGTH = 500


def defaults_for(algo: str) -> dict[str, Any]:
    """Every settable key of ``algo`` with its default: the base keys plus its policy options."""
    return {**BASE_DEFAULTS, **get_algorithm(algo).options}


#: Keys that say which run a config is (beside the training keys), with their types.
IDENTITY_KEYS: dict[str, type] = {
    "algo": str,
    "task": str,
    "task_requested": str,
    "seed": int,
    "total_steps": int,
    "experiment": str,
    "variant": str,
}


def variant_of(cfg: dict[str, Any]) -> str:
    """The variant name a config's own keys give (its non-default training keys, sorted)."""
    defaults = defaults_for(cfg["algo"])
    return variant_name(cfg["algo"], {k: cfg[k] for k in defaults if k in cfg}, defaults)


def resolve_config(
    algo: str,
    task: str,
    seed: int,
    steps: int,
    overrides: dict[str, Any],
    experiment: str = "default",
) -> dict[str, Any]:
    """The fully resolved run specification, as written to config.yaml (checked)."""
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
        **defaults,
        **overrides,
    }
    return check_config(cfg)


def check_config(cfg: Any, where: str = "", rebuild_variant: bool = False) -> dict[str, Any]:
    """Every check of a run configuration, in one place for the command line, ``run --from``,
    experiments.yaml and checkpoints: the keys, their types and their ranges.

    ``rebuild_variant`` replaces a stored ``variant`` by the one the config's keys give, so
    that a config file cannot name its own directory. Returns ``cfg``; raises UsageError
    (prefixed by ``where``) naming the first bad key.
    """

    def fail(message: str) -> UsageError:
        return UsageError(f"{where}{message}")

    if not isinstance(cfg, dict):
        raise fail(f"a run configuration must be a mapping, got {type(cfg).__name__}")
    algo = cfg.get("algo")
    if not is_algorithm(algo):
        try:
            get_algorithm(str(algo))
        except UsageError as exc:
            raise fail(str(exc)) from None
    defaults = defaults_for(algo)
    expected = {**IDENTITY_KEYS, **{k: type(v) for k, v in defaults.items()}}
    for key in cfg:
        if key not in expected:
            raise fail(f"unknown key '{key}' for algorithm '{algo}'")
    for key, kind in expected.items():
        if key not in cfg:
            raise fail(f"missing key '{key}'")
        if not _has_type(cfg[key], kind):
            raise fail(f"{key} must be {_KIND_NAMES.get(kind, kind.__name__)}, got {cfg[key]!r}")
    if rebuild_variant:
        cfg["variant"] = variant_of(cfg)
    try:
        if resolve_task(cfg["task"]).name != cfg["task"]:
            raise fail(f"task must be a Metaworld 3 name, got '{cfg['task']}'")
        check_name(cfg["experiment"], "experiment")
        check_name(cfg["variant"], "variant")
        for key, low in (("seed", 0), ("total_steps", 1)):
            if cfg[key] < low:
                raise fail(f"{key} must be at least {low}, got {cfg[key]}")
        if cfg["seed"] >= SEED_LIMIT:
            raise fail(f"seed must be below 2³² = {SEED_LIMIT}, got {cfg['seed']}")
        _check_ranges(cfg)
        validate_options(cfg)
    except UsageError as exc:
        if where and str(exc).startswith(where):
            raise
        raise fail(str(exc)) from None
    if cfg["compile"] and not compiler_available():
        raise fail(
            "compile=true needs a C++ compiler (g++ or c++) on PATH and Python's C headers "
            "(Python.h) for torch.compile"
        )
    return cfg


_KIND_NAMES = {
    bool: "true or false",
    int: "an integer",
    float: "a number",
    str: "a string",
    list: "a list of integers like 64,64",
}


def _has_type(value: Any, kind: type) -> bool:
    if kind is bool:
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if kind is float:
        return isinstance(value, int | float)
    if kind is list:
        return isinstance(value, list) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        )
    return isinstance(value, kind)


def _check_ranges(cfg: dict[str, Any]) -> None:
    """The ranges of the training keys; UsageError naming the key."""
    for key in ("learning_rate", "lds_learning_rate", "clip", "max_grad_norm"):
        if not (math.isfinite(cfg[key]) and cfg[key] > 0):
            raise UsageError(f"{key} must be a positive number, got {cfg[key]}")
    for key in ("entropy_coef", "value_coef"):
        if not (math.isfinite(cfg[key]) and cfg[key] >= 0):
            raise UsageError(f"{key} must be a non-negative number, got {cfg[key]}")
    if not math.isfinite(cfg["init_log_std"]):
        raise UsageError(f"init_log_std must be a finite number, got {cfg['init_log_std']}")
    if not 0 < cfg["gamma"] <= 1:
        raise UsageError(f"gamma must be in (0, 1], got {cfg['gamma']}")
    if not 0 <= cfg["gae_lambda"] <= 1:
        raise UsageError(f"gae_lambda must be in [0, 1], got {cfg['gae_lambda']}")
    widths = cfg["hidden_sizes"]
    if not widths or any(width < 1 for width in widths):
        raise UsageError(f"hidden_sizes must be one or more positive widths, got {widths}")
    if len(widths) > MAX_LAYERS or max(widths) > MAX_WIDTH:
        raise UsageError(
            f"hidden_sizes {widths}: at most {MAX_LAYERS} layers of at most {MAX_WIDTH} units "
            "(a policy this machine can train)"
        )
    if not -20 <= cfg["init_log_std"] <= 5:
        raise UsageError(f"init_log_std must be in [-20, 5], got {cfg['init_log_std']}")
    if cfg["batch_size"] > MAX_BATCH:
        raise UsageError(
            f"batch_size must be at most {MAX_BATCH:,} env steps, got {cfg['batch_size']}"
        )
    for key in ("batch_size", "num_envs", "episode_length", "epochs", "minibatches"):
        if cfg[key] < 1:
            raise UsageError(f"{key} must be at least 1, got {cfg[key]}")
    if cfg["episode_length"] > MAX_EPISODE_LENGTH:
        raise UsageError(f"episode_length must be at most {MAX_EPISODE_LENGTH} (Metaworld's limit)")
    one_round = cfg["num_envs"] * cfg["episode_length"]
    if cfg["batch_size"] < one_round:
        raise UsageError(
            f"batch_size {cfg['batch_size']} is below one round of num_envs × episode_length = "
            f"{one_round} env steps (an iteration collects whole episodes of every env)"
        )
    for key in ("eval_every", "eval_episodes", "minibatch_size"):
        if cfg[key] < 0:
            raise UsageError(f"{key} must be non-negative, got {cfg[key]}")
    if cfg["grad_clip"] not in GRAD_CLIP_CHOICES:
        raise UsageError(
            f"grad_clip must be one of {', '.join(GRAD_CLIP_CHOICES)}, got {cfg['grad_clip']}"
        )
    for key, choices in (
        ("env", ENV_CHOICES),
        ("goals", GOAL_CHOICES),
        ("minibatch_unit", MINIBATCH_UNIT_CHOICES),
    ):
        if cfg[key] not in choices:
            raise UsageError(f"{key} must be one of {', '.join(choices)}, got {cfg[key]}")
    _check_demo_keys(cfg)
    if cfg["credit"] not in CREDIT_CHOICES:
        raise UsageError(f"credit must be one of {', '.join(CREDIT_CHOICES)}, got {cfg['credit']}")


def _check_demo_keys(cfg: dict[str, Any]) -> None:
    """The ranges of the learning-from-demonstration keys."""
    for key in ("demos", "bc_epochs", "critic_warmup"):
        if cfg[key] < 0:
            raise UsageError(f"{key} must be non-negative, got {cfg[key]}")
    for key in ("bc_candidates", "selection_episodes"):
        if cfg[key] < 1:
            raise UsageError(f"{key} must be at least 1, got {cfg[key]}")
    for key in ("demo_lr_scale", "demo_critic_lr_scale"):
        if not (math.isfinite(cfg[key]) and cfg[key] > 0):
            raise UsageError(f"{key} must be a positive number, got {cfg[key]}")
    for key in ("demo_coef", "demo_anchor", "demo_target_kl"):
        if not (math.isfinite(cfg[key]) and cfg[key] >= 0):
            raise UsageError(f"{key} must be a non-negative number, got {cfg[key]}")
    if cfg["demo_kl_stop"] not in DEMO_KL_STOP_CHOICES:
        choices = ", ".join(DEMO_KL_STOP_CHOICES)
        raise UsageError(f"demo_kl_stop must be one of {choices}, got {cfg['demo_kl_stop']}")
    if cfg["demo_goals"] not in DEMO_GOAL_CHOICES:
        choices = ", ".join(DEMO_GOAL_CHOICES)
        raise UsageError(f"demo_goals must be one of {choices}, got {cfg['demo_goals']}")
    if not 0 <= cfg["demo_decay"] <= 1:
        raise UsageError(f"demo_decay must be in [0, 1], got {cfg['demo_decay']}")
    for key in ("bc_shift", "demo_shift"):
        if not (math.isfinite(cfg[key]) and cfg[key] >= 0):
            raise UsageError(f"{key} must be a non-negative number, got {cfg[key]}")
    if not math.isfinite(cfg["demo_log_std"]):
        raise UsageError(f"demo_log_std must be a finite number, got {cfg['demo_log_std']}")
    digest = cfg["demo_file"]
    if digest and not (len(digest) == DIGEST_LENGTH and all(c in HEX for c in digest)):
        raise UsageError(f"demo_file must be a {DIGEST_LENGTH}-digit hex digest, got '{digest}'")
    if digest and cfg["demos"] < 1:
        raise UsageError("demo_file needs demos of at least 1 (the file's episodes)")


#: Hex digits of a demo file's digest (config key ``demo_file``).
DIGEST_LENGTH = 16
HEX = "0123456789abcdef"


def key_table() -> list[tuple[str, str, str, str]]:
    """Every config key: (key, default, the algorithms that take it, meaning); a policy option
    whose default differs between algorithms lists each algorithm's."""
    rows = [(k, format_value(v), "all", KEY_MEANINGS[k]) for k, v in BASE_DEFAULTS.items()]
    options: dict[str, dict[str, Any]] = {}
    meanings = dict(KEY_MEANINGS)
    for name, algorithm in algorithms().items():
        for key, value in algorithm.options.items():
            options.setdefault(key, {})[name] = value
        meanings = {**algorithm.meanings, **meanings}
    for key, by_algo in options.items():
        defaults = {format_value(v) for v in by_algo.values()}
        if len(defaults) == 1:
            default = defaults.pop()
        else:
            default = ", ".join(f"{format_value(v)} ({a})" for a, v in by_algo.items())
        rows.append((key, default, ", ".join(by_algo), meanings.get(key, "")))
    return rows


def resolve_seeds(
    algo: str,
    task: str,
    seeds: list[int],
    steps: int | None,
    pairs: list[str],
    experiment: str = "default",
    demo_overrides: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """The configs of ``dldsctl run --algo A --task T``: one per seed, ``--set`` pairs parsed
    and every key checked (``steps`` None: ``DEFAULT_STEPS``); ``demo_overrides``: the demos
    and demo_file keys of ``run --demos FILE``."""
    defaults = defaults_for(algo)
    overrides = parse_overrides(pairs, defaults, algo)
    if "demo_file" in overrides:
        raise UsageError("demo_file is set by `run --demos FILE`, not by --set")
    if "demos" in overrides and overrides["demos"] < 1:
        raise UsageError(
            f"--set demos={overrides['demos']}: demos must be at least 1 (leave the key out to "
            "train without demonstrations)"
        )
    overrides.update(demo_overrides or {})
    budget = steps if steps is not None else DEFAULT_STEPS
    return [resolve_config(algo, task, s, budget, overrides, experiment) for s in seeds]


def from_stored(stored: dict[str, Any], where: str, steps: int | None) -> dict[str, Any]:
    """The config of ``run --from``: a stored config.yaml (already read), with the budget
    ``steps`` if given, checked like any other and with its variant rebuilt from its keys."""
    cfg = dict(stored)
    if steps is not None:
        cfg["total_steps"] = steps
    return check_config(cfg, where, rebuild_variant=True)
