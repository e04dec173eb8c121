"""rl_zoo3 launcher: TAD, its variants and the reward-informed baselines as rl_zoo3 algorithms.

rl_zoo3 fixes ``--algo``'s choices from its ``ALGOS`` dict when ``train()`` / ``enjoy()`` build
their parsers, which is *before* ``--gym-packages`` are imported, so a gym package cannot add
an algorithm. This module adds the names to that very dict (``rl_zoo3.utils.ALGOS``, which
``rl_zoo3.train``, ``rl_zoo3.enjoy`` and ``rl_zoo3.exp_manager`` all share by reference), points
``--conf-file`` at ``zoo_configs/<algo>.yml`` and ``--gym-packages`` at ``tad_envs``, then runs
rl_zoo3's own scripts unchanged::

    python -m sb3_tad.experiments.zoo train --algo tad --env TadCheetahSpeed-v0 --seed 0
    python -m sb3_tad.experiments.zoo enjoy --algo tad --env TadCheetahSpeed-v0 -f logs --load-best
    python -m sb3_tad.experiments.zoo enjoy --algo tad --env TadHalfCheetahFwdBack-v0 -f trained   # a shipped agent
    python -m sb3_tad.experiments.zoo plot_train --algo tad --env TadCheetahSpeed-v0 -f logs

Every rl_zoo3 option works (``-n``, ``--eval-freq``, ``--eval-env-kwargs``, ``-params``...);
``evaluations.npz``, ``best_model.zip``, monitor logs and rl_zoo3's plots come out as for SB3's
algorithms. rl_zoo3's evaluation env is made with the training kwargs, i.e. on the *train* split, so
``best_model.zip`` is selected without looking at test tasks; ``--eval-env-kwargs split:"'test'"``
tracks the test split instead. Per-task, per-split numbers: ``python -m sb3_tad.experiments.evaluation``.

Names that differ only by a flag (``tad`` / ``tad_sc`` / ``tad_param``, ``sac`` / ``sac_r``) map to
one class: the YAML of each name sets the flag or the ``env_wrapper``.
"""

from __future__ import annotations

import importlib
import importlib.resources
import runpy
import sys
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

#: Where ``zoo_configs/<algo>.yml`` live: the ``zoo_configs`` package data (the repository's top-level folder).
CONFIG_DIR = Path(str(importlib.resources.files("zoo_configs")))

#: zoo name -> ``"module:Class"``. Imported lazily, so the SB3 baselines work while an
#: optional algorithm (or its dependencies) is missing.
ALGORITHMS: dict[str, str] = {
    "tad": "sb3_tad.tad:TAD",
    "tad_sc": "sb3_tad.tad:TAD",
    "tad_param": "sb3_tad.tad:TAD",
    "dreamer": "sb3_tad.tad:Dreamer",
    "dreamer_r": "sb3_tad.tad:DreamerWithReward",
    "planet": "sb3_tad.planet:PlaNet",
    "sac": "stable_baselines3:SAC",
    "sac_r": "stable_baselines3:SAC",
    "ppo": "stable_baselines3:PPO",
    "recurrentppo": "sb3_contrib:RecurrentPPO",
    "recurrentppo_r": "sb3_contrib:RecurrentPPO",
}

#: zoo name -> the name used in the paper's tables.
LABELS: dict[str, str] = {
    "tad": "TAD-CE",
    "tad_sc": "TAD-SC",
    "tad_param": "TAD-Continuous",
    "dreamer": "Dreamer",
    "dreamer_r": "Dreamer w/ r",
    "planet": "PlaNet",
    "sac": "SAC",
    "sac_r": "SAC w/ r",
    "ppo": "PPO",
    "recurrentppo": "RecurrentPPO",
    "recurrentppo_r": "RecurrentPPO w/ r (RL2)",
}

#: Modules imported by every launched script so the suite's ids are registered.
GYM_PACKAGES: tuple[str, ...] = ("tad_envs",)

_IMPORT_ERRORS: dict[str, str] = {}


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    """The SB3 class behind a zoo name (``"tad"``, ``"sac_r"``...; rl_zoo3's own names work too).

    :param name: a key of :data:`ALGORITHMS` or of ``rl_zoo3.ALGOS``
    :return: the algorithm class
    """
    if name in ALGORITHMS:
        module_name, class_name = ALGORITHMS[name].split(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as e:
            raise ImportError(f"algorithm {name!r} needs {module_name}, which failed to import: {e}") from e
        return getattr(module, class_name)
    from rl_zoo3.utils import ALGOS

    if name in ALGOS:
        return ALGOS[name]
    raise ValueError(f"unknown algorithm {name!r}: expected one of {sorted(set(ALGORITHMS) | set(ALGOS))}")


def register_algorithms() -> dict[str, str]:
    """Add every importable name of :data:`ALGORITHMS` to ``rl_zoo3.utils.ALGOS`` (idempotent).

    :return: name -> import error for the names that could not be registered
    """
    from rl_zoo3.utils import ALGOS

    _IMPORT_ERRORS.clear()
    for name in ALGORITHMS:
        try:
            ALGOS[name] = algorithm_class(name)
        except ImportError as e:
            _IMPORT_ERRORS[name] = str(e)
    return dict(_IMPORT_ERRORS)


def config_path(algo: str) -> Path:
    """The YAML of ``algo`` in :data:`CONFIG_DIR`."""
    return CONFIG_DIR / f"{algo}.yml"


def load_hyperparams(algo: str, env_id: str, conf_file: str | Path | None = None) -> dict[str, Any]:
    """The (unprocessed) hyperparameters of ``algo`` for ``env_id``, as rl_zoo3 would read them.

    :param algo: zoo name
    :param env_id: environment id (a key of the YAML, or ``default`` when it has one)
    :param conf_file: YAML to read instead of ``zoo_configs/<algo>.yml``
    """
    import yaml

    path = Path(conf_file) if conf_file is not None else config_path(algo)
    if not path.is_file():
        raise FileNotFoundError(f"no hyperparameter file for {algo!r}: {path} does not exist")
    with open(path) as f:
        entries = yaml.safe_load(f)
    if env_id in entries:
        return dict(entries[env_id])
    if "default" in entries:
        return dict(entries["default"])
    raise ValueError(f"{path} has no entry for {env_id!r} (and no 'default')")


def budget(algo: str, env_id: str, conf_file: str | Path | None = None) -> int:
    """The env-step budget of ``algo`` on ``env_id``: ``n_timesteps`` of its YAML entry (rl_zoo3's default run).

    :raises ValueError: the entry has no ``n_timesteps``
    """
    hyperparams = load_hyperparams(algo, env_id, conf_file)
    if "n_timesteps" not in hyperparams:
        path = Path(conf_file) if conf_file is not None else config_path(algo)
        raise ValueError(f"{path}: the entry for {env_id!r} has no n_timesteps, so {algo!r} has no budget there (pass one)")
    return int(float(hyperparams["n_timesteps"]))


# ----------------------------------------------------------------------------- argv editing
def _option_value(argv: Sequence[str], *names: str) -> str | None:
    for i, token in enumerate(argv):
        for name in names:
            if token == name and i + 1 < len(argv):
                return argv[i + 1]
            if token.startswith(name + "="):
                return token.split("=", 1)[1]
    return None


def _has_option(argv: Sequence[str], *names: str) -> bool:
    return any(token == name or token.startswith(name + "=") for token in argv for name in names)


def _with_gym_packages(argv: list[str]) -> list[str]:
    # nargs="+" keeps only the last occurrence, so extend an existing list in place.
    argv = list(argv)
    if "--gym-packages" in argv:
        i = argv.index("--gym-packages") + 1
        given = []
        while i + len(given) < len(argv) and not argv[i + len(given)].startswith("-"):
            given.append(argv[i + len(given)])
        missing = [pkg for pkg in GYM_PACKAGES if pkg not in given]
        return argv[:i] + missing + argv[i:]
    return argv + ["--gym-packages", *GYM_PACKAGES]


def _with_num_threads(argv: list[str]) -> list[str]:
    return argv if _has_option(argv, "--num-threads") else [*argv, "--num-threads", "1"]


def _check_algo(argv: Sequence[str], default: str) -> str:
    algo = _option_value(argv, "--algo") or default
    if algo in _IMPORT_ERRORS:
        raise ImportError(f"cannot run --algo {algo}: {_IMPORT_ERRORS[algo]}")
    return algo


def train_argv(argv: Sequence[str]) -> list[str]:
    """rl_zoo3 ``train`` arguments with this project's defaults filled in.

    Adds ``--conf-file zoo_configs/<algo>.yml`` (for this project's names, unless given),
    ``tad_envs`` to ``--gym-packages`` and ``--num-threads 1`` unless given (``--num-threads -1``
    keeps torch's default): with torch's default pool, one busy neighbour process on a small CPU
    slows training several-fold (``benchmarks/README.md``, "Torch threads").
    """
    argv = list(argv)
    algo = _check_algo(argv, default="ppo")
    if algo in ALGORITHMS and not _has_option(argv, "--conf-file", "-conf"):
        argv += ["--conf-file", str(config_path(algo))]
    return _with_gym_packages(_with_num_threads(argv))


def enjoy_argv(argv: Sequence[str]) -> list[str]:
    """rl_zoo3 ``enjoy`` arguments with this project's defaults filled in.

    ``-f logs`` instead of rl_zoo3's ``rl-trained-agents`` (which triggers a Hub download) and
    ``--no-render`` unless ``--render`` is given: the suite renders ``rgb_array`` only, and
    rl_zoo3's enjoy asks for ``render_mode="human"`` (use ``record_video`` for videos);
    ``--num-threads 1`` unless given, as for ``train``.
    """
    argv = _with_num_threads(list(argv))
    _check_algo(argv, default="ppo")
    if not _has_option(argv, "-f", "--folder"):
        argv += ["--folder", "logs"]
    if "--render" in argv:
        argv.remove("--render")
    elif "--no-render" not in argv:
        argv.append("--no-render")
    return _with_gym_packages(argv)


@contextmanager
def _patched_argv(prog: str, argv: Sequence[str]):
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        yield
    finally:
        sys.argv = saved


class _EnjoyLoader:
    """Stands in for an algorithm class in ``ALGOS`` while enjoying: ``load`` with a 1-step buffer.

    rl_zoo3's enjoy shrinks the replay buffer only for its own off-policy names; without this a
    ``sac_r`` or ``tad`` model would allocate its full training buffer just to be watched.
    """

    def __init__(self, cls: type[BaseAlgorithm]) -> None:
        self.cls = cls

    def load(self, path: Any, **kwargs: Any) -> BaseAlgorithm:
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

        if issubclass(self.cls, OffPolicyAlgorithm):
            kwargs.setdefault("buffer_size", getattr(self.cls, "enjoy_buffer_size", 1))
        return self.cls.load(path, **kwargs)


def train(argv: Sequence[str] | None = None) -> None:
    """Run ``rl_zoo3.train`` with this project's algorithms registered (see :func:`train_argv`)."""
    register_algorithms()
    argv = train_argv(sys.argv[1:] if argv is None else argv)
    from rl_zoo3.train import train as zoo_train

    with _patched_argv("sb3_tad.experiments.zoo train", argv):
        zoo_train()


def enjoy(argv: Sequence[str] | None = None) -> None:
    """Run ``rl_zoo3.enjoy`` with this project's algorithms registered (see :func:`enjoy_argv`)."""
    register_algorithms()
    argv = enjoy_argv(sys.argv[1:] if argv is None else argv)
    from sb3_tad.experiments import trained

    folder, env_id, algo = _option_value(argv, "-f", "--folder"), _option_value(argv, "--env"), _option_value(argv, "--algo")
    if folder and env_id and algo and trained.is_shipped(folder, env_id, algo):
        # a shipped agent (trained/<env>/<algo>.zip): run rl_zoo3's enjoy on a temporary rl_zoo3 layout of it
        with trained.zoo_layout(folder, env_id, algo) as layout:
            return _enjoy(_set_option(_set_option(argv, ("-f", "--folder"), str(layout)), ("--exp-id",), "1"))
    _enjoy(argv)


def _set_option(argv: Sequence[str], names: Sequence[str], value: str) -> list[str]:
    """``argv`` with the option ``names`` (any spelling) set to ``value``."""
    out: list[str] = []
    skip = False
    for token in argv:
        if skip:
            skip = False
        elif token in names:
            skip = True
        elif not any(token.startswith(name + "=") for name in names):
            out.append(token)
    return [*out, names[-1], value]


def _enjoy(argv: list[str]) -> None:
    from rl_zoo3.utils import ALGOS
    from rl_zoo3.enjoy import enjoy as zoo_enjoy

    saved = dict(ALGOS)
    for name in ALGORITHMS:
        if name in ALGOS:
            ALGOS[name] = _EnjoyLoader(ALGOS[name])  # type: ignore[assignment]
    try:
        with _patched_argv("sb3_tad.experiments.zoo enjoy", argv):
            zoo_enjoy()
    finally:
        ALGOS.clear()
        ALGOS.update(saved)


def _passthrough(
    module: str, function: str | None = None, add_gym_packages: bool = False
) -> Callable[[Sequence[str] | None], None]:
    """A command running ``module.function()`` (or ``module`` as a script) with patched argv."""

    def run(argv: Sequence[str] | None = None) -> None:
        register_algorithms()
        args = list(sys.argv[1:] if argv is None else argv)
        if add_gym_packages:
            args = _with_gym_packages(args)
        with _patched_argv(f"sb3_tad.experiments.zoo {function or module}", args):
            if function is None:
                # record_video has no function: its body lives under `if __name__ == "__main__"`.
                runpy.run_module(module, run_name="__main__", alter_sys=False)
            else:
                getattr(importlib.import_module(module), function)()

    return run


COMMANDS: dict[str, Callable[[Sequence[str] | None], None]] = {
    "train": train,
    "enjoy": enjoy,
    "record_video": _passthrough("rl_zoo3.record_video", add_gym_packages=True),
    "plot_train": _passthrough("rl_zoo3.plots", "plot_train"),
    "all_plots": _passthrough("rl_zoo3.plots", "all_plots"),
    "plot_from_file": _passthrough("rl_zoo3.plots", "plot_from_file"),
}


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m sb3_tad.experiments.zoo {train,enjoy,record_video,plot_train,all_plots,plot_from_file} ...``"""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        print("commands:", ", ".join(COMMANDS))
        print("algorithms:", ", ".join(f"{k} ({LABELS[k]})" for k in ALGORITHMS))
        return
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        raise SystemExit(f"unknown command {command!r}: expected one of {', '.join(COMMANDS)}")
    COMMANDS[command](rest)


if __name__ == "__main__":
    main()
