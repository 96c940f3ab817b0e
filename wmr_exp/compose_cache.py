"""Compose a sweep's job configs once per shape instead of once per job.

Hydra composes every job of a multirun from scratch (defaults tree, YAML files, schema merges:
0.1-0.5 s a job here), and the basic sweeper does it twice per job: once to check the batch is
legal, once more in the launcher.  For a batch of hundreds of short runs this is most of the
wall time.  Jobs of one sweep usually differ only in the values of a few keys (``seed=3``,
``controller.kc=2``): such a job's config is the first composed job's config with those values
re-applied, by Hydra's own override code and then the Hydra node's per-job fields
(``overrides.task``, ``job.override_dirname``) set as Hydra sets them.

A sweep over plain values needs no job composition at all: Hydra composes the multirun's own
config with every override but the sweeps (and without ``hydra.sweeper.params``), so a job is
that config with its values of the swept keys, when its other overrides are the multirun's own.

The sweeper's legality check only needs to know that a job composes: ``SweepConfigCache.check``
applies a derived job's values to one scratch copy of its source, shared by the check's jobs.

`SweepConfigCache` wraps a config loader's ``load_sweep_config`` with those shortcuts.  Anything
else (a group choice or ``+key``/``~key`` not seen in a composed job, a Hydra override, a value
Hydra rejects) goes through the real composition, so errors read exactly as without the cache.
Equality with Hydra's own composition is checked in ``tests/test_compose_cache.py``.  Both
shortcuts take a value for a value: a defaults list that chose an option by interpolating one
(``- plant: ${name}``) would need the composition again, and no config under conf/ has one (a
test checks).
"""

from __future__ import annotations

import contextlib

import copy
import os
import pickle
from typing import Any, Sequence

from omegaconf import DictConfig, OmegaConf


def copy_config(cfg: DictConfig, *, pickled: bool = True) -> DictConfig:
    """A deep copy of a config, node for node (types, flags, parents; tests/test_compose_cache.py)
    through OmegaConf's pickle support: ~2.3x faster than ``copy.deepcopy`` (3.3 against 7.6 ms
    for a whole job config with its Hydra node), whose Python-level recursion dominates.  Pickle
    refers to a node's structured-config class by name and refuses one that name no longer
    reaches (a plugin module Hydra has imported twice, as in a joblib worker): then a deep copy
    (``pickled=False``: the deep copy at once)."""
    if pickled:
        try:
            return pickle.loads(pickle.dumps(cfg, protocol=pickle.HIGHEST_PROTOCOL))
        except Exception:  # noqa: BLE001  (whatever pickle refuses, the deep copy is the reference)
            pass
    return copy.deepcopy(cfg)


def _picklable(cfg: DictConfig) -> bool:
    try:
        pickle.dumps(cfg, protocol=pickle.HIGHEST_PROTOCOL)
        return True
    except Exception:  # noqa: BLE001
        return False


def _scalar_changes(cfg: DictConfig, overrides: list) -> bool:
    """Whether every override assigns a plain scalar to an existing value node of ``cfg`` (an
    assignment that keeps the node, so that its outcome depends on the node and the value only)."""
    from omegaconf import ValueNode

    for o in overrides:
        if not isinstance(o.value(), (str, int, float, bool, type(None))):
            return False
        node: Any = cfg
        for part in o.key_or_group.split("."):
            if not isinstance(node, DictConfig):
                return False
            try:
                node = node._get_node(part, throw_on_missing_key=False)
            except Exception:  # noqa: BLE001  (a key the node refuses)
                return False
            if node is None:
                return False
        if not isinstance(node, ValueNode):
            return False
    return True


def _parts(defaults: Any, repo: Any, cfg: DictConfig) -> tuple[tuple, frozenset] | None:
    """(outside, groups) of a composition, from the defaults list Hydra merged it from.

    ``groups``: the config groups whose chosen option is self-contained: it and everything it
    brings in (its schema, other options it extends) are merged into the group's own package
    only, and none of them overrides another group's choice.  ``outside``: every other entry of
    the defaults list, in merge order.  Two compositions with the same ``outside`` merge the same
    configs at the same places outside those groups, so a group's subtree in one is the subtree
    the other would have with that choice: Hydra merges the list in order, and the entries
    outside write into the group only at their own places (``_self_`` of the primary config or
    a preset), which are the same in both."""
    if not defaults or repo is None:
        return None
    parent = {}
    for d in defaults:
        if d.config_path in parent:
            return None  # a config merged twice: not worked out here
        parent[d.config_path] = d.parent
    choices = cfg.hydra.runtime.choices
    roots = {f"{g}/{c}": g for g, c in choices.items() if c is not None and not g.startswith("hydra/")}
    owner, contained = {}, {g: True for g in roots.values()}
    for d in defaults:
        path, seen = d.config_path, set()
        while path is not None and path not in roots and path not in seen:
            seen.add(path)
            path = parent.get(path)
        group = roots.get(path)
        owner[d.config_path] = group
        if group is None:
            continue
        if not (d.package == group or (d.package or "").startswith(group + ".")):
            contained[group] = False
        loaded = repo.load_config(d.config_path)
        if loaded is None or any(getattr(x, "override", False) for x in (loaded.defaults_list or [])):
            contained[group] = False
    outside = tuple((d.config_path, d.package, d.is_self) for d in defaults
                    if owner[d.config_path] is None or not contained[owner[d.config_path]])
    return outside, frozenset(g for g, ok in contained.items() if ok)


class SweepConfigCache:
    """Drop-in ``load_sweep_config`` for one master config (see the module docstring)."""

    def __init__(self, loader: Any, *, keep: bool = True) -> None:
        from hydra.core.override_parser.overrides_parser import OverridesParser

        self._loader = loader
        self._compose = loader.load_sweep_config  # the real composition
        self._parser = OverridesParser.create()
        # (id of the master, shape) -> {fixed overrides: (config, its group choices as a dict,
        # what `_parts` made of its composition)}
        self._bases: dict[tuple, dict[tuple, tuple[DictConfig, dict, Any]]] = {}
        self._pickled: dict[int, bool] = {}  # id of a base -> whether pickle copies it
        # keep=True: a config made for the sweeper's legality check is kept for the launcher's
        # request of the same job (the check and the launch share this loader); one queued
        # config per check, so jobs with equal overrides (seed=0,0) get one config each.  The
        # launcher says when its requests begin and end (`launching`): the check's requests
        # through the loader (another sweeper's) queue, the launcher's take from the queue
        self._keep = keep
        self._pending: dict[tuple, list[DictConfig]] = {}
        self._launching = False
        self.composed = 0  # full compositions (tests count them)
        self.derived = 0
        self.from_master = 0  # of the derived: from the multirun's own composition
        self.checked = 0  # jobs the legality check passed on a scratch copy (``check``)
        self.assembled = 0  # jobs assembled from the subtrees of composed ones (``_assemble``)
        self._parsed: dict[tuple, list] = {}  # the last few jobs' parsed overrides
        self._assembled_parts = None
        self._scratch: dict[int, DictConfig] = {}  # id of a source -> its scratch copy
        self._masters: dict[int, tuple] = {}  # id -> (master config, _master_sweeps' answer)

    def install(self) -> "SweepConfigCache":
        """Route the loader's ``load_sweep_config`` through this cache (the sweeper and the
        launcher share the loader, so the sweeper's legality check uses it too)."""
        self._loader.load_sweep_config = self.load_sweep_config
        return self

    def _parse(self, overrides: list) -> list:
        """Hydra's parse of a job's overrides; the check, the derivation and the remembering of
        one job parse it once (~1 ms a job; Hydra only reads the parsed overrides)."""
        key = tuple(overrides)
        if key not in self._parsed:
            if len(self._parsed) >= 8:
                self._parsed.pop(next(iter(self._parsed)))
            self._parsed[key] = self._parser.parse_overrides(overrides=list(overrides))
        return self._parsed[key]

    @staticmethod
    def _shape(parsed: list) -> tuple | None:
        """Which overrides a job has, in order; None if it must be composed (a Hydra override)."""
        if any(o.is_hydra_override() for o in parsed):
            return None
        return tuple((o.key_or_group, o.type, o.package) for o in parsed)

    @staticmethod
    def _fixed(parsed: list, choices) -> tuple:
        """The overrides that must be equal for a config to be derived: all but plain value
        changes (``key=value`` of a key that is not a config group); those may differ."""
        from hydra.core.override_parser.types import OverrideType

        return tuple(None if (o.type == OverrideType.CHANGE and o.package is None and o.key_or_group not in choices)
                     else o.input_line for o in parsed)

    def load_sweep_config(self, master_config: DictConfig, sweep_overrides: Sequence[str]) -> DictConfig:
        overrides = list(sweep_overrides)
        key = (id(master_config), tuple(overrides))
        if not self._launching:  # the sweeper's check (through the loader)
            cfg = self._load(master_config, overrides)
            if self._keep:
                self._pending.setdefault(key, []).append(cfg)
            return cfg
        queued = self._pending.get(key)
        if queued:  # composed for the legality check: each config handed over once
            cfg = queued.pop(0)
            if not queued:
                del self._pending[key]
            return cfg
        return self._load(master_config, overrides)

    @contextlib.contextmanager
    def launching(self):
        """The launcher's requests (``with cache.launching(): ...``): each takes a config the
        check made for its job, or makes one; none is kept.  What is left unclaimed at the end
        goes."""
        self._launching = True
        try:
            yield self
        finally:
            self._launching = False
            self._pending.clear()

    def _load(self, master_config: DictConfig, overrides: list) -> DictConfig:
        cfg = self._derive(master_config, overrides)
        if cfg is not None:
            self.derived += 1
        else:
            cfg = self._assemble(master_config, overrides)
            if cfg is not None:
                self.assembled += 1
                parts = self._assembled_parts
            else:
                cfg, parts = self._composed(master_config, overrides)
                self.composed += 1
            self._remember(master_config, overrides, cfg, parts=parts)
        return cfg

    def _remember(self, master_config: DictConfig, overrides: list, cfg: DictConfig, *, parts=None) -> None:
        parsed = self._parse(overrides)
        shape = self._shape(parsed)
        if shape is None:
            return
        # group choices (controller=pd, +experiment=x) change the defaults tree: equal in every
        # job derived from this one
        choices = OmegaConf.to_container(cfg.hydra.runtime.choices)  # plain: looked up per job
        fixed = self._fixed(parsed, choices)
        base = copy_config(cfg)
        self._bases.setdefault((id(master_config), shape), {})[fixed] = (base, choices, parts)
        self._pickled[id(base)] = _picklable(base)  # asked once per base, not once per job

    def _composed(self, master_config: DictConfig, overrides: list) -> tuple[DictConfig, Any]:
        """Hydra's composition of a job, and what `_parts` makes of the defaults list Hydra
        composed it from (None if nothing)."""
        loader, seen = self._loader, {}
        own = loader.__dict__.get("_compose_config_from_defaults_list")
        real = loader._compose_config_from_defaults_list

        def recording(*args, **kwargs):
            seen.update(defaults=kwargs.get("defaults", args[0] if args else None),
                        repo=kwargs.get("repo", args[1] if len(args) > 1 else None))
            return real(*args, **kwargs)

        loader._compose_config_from_defaults_list = recording  # this composition's only
        try:
            cfg = self._compose(master_config, overrides)
        finally:
            if own is None:
                del loader._compose_config_from_defaults_list
            else:
                loader._compose_config_from_defaults_list = own
        try:
            parts = _parts(seen.get("defaults"), seen.get("repo"), cfg)
        except Exception:  # noqa: BLE001  (then this base is only derived from, as before)
            parts = None
        return cfg, parts

    def _assemble(self, master_config: DictConfig, overrides: list) -> DictConfig | None:
        """A job whose group choices were each composed in some job, though not together
        (``controller=lqr disturbance=step`` after ``controller=lqr disturbance=paper`` and
        ``controller=pd disturbance=step``): a composed job's config with the subtree of each
        other choice taken from a composed job that has it (see `_parts` for when that is
        Hydra's composition), then its values; None if there is none such."""
        from hydra._internal.config_loader_impl import ConfigLoaderImpl
        from hydra.core.override_parser.types import OverrideType

        self._assembled_parts = None
        try:
            parsed = self._parse(overrides)
        except Exception:  # noqa: BLE001  (Hydra reports it)
            return None
        shape = self._shape(parsed)
        if shape is None:
            return None
        bases = [(fixed, base, choices, parts) for fixed, (base, choices, parts)
                 in self._bases.get((id(master_config), shape), {}).items() if parts is not None]
        if not bases:
            return None
        for fixed, base, choices, parts in bases:
            want = self._fixed(parsed, choices)
            outside, groups = parts
            diff = [i for i, (a, b) in enumerate(zip(fixed, want)) if a != b]
            if not diff or any(not (parsed[i].type == OverrideType.CHANGE and parsed[i].package is None
                                    and parsed[i].key_or_group in groups) for i in diff):
                continue
            swapped = {parsed[i].key_or_group for i in diff}
            others = {k: v for k, v in choices.items() if k not in swapped}
            donors = {}
            for i in diff:
                # a donor merged the same configs outside its groups, and has the same choices
                # elsewhere (a nested group's choice would otherwise come from the wrong job)
                donor = next((b for f, b, bc, pp in bases if f[i] == want[i] and pp[0] == outside
                              and parsed[i].key_or_group in pp[1]
                              and {k: v for k, v in bc.items() if k not in swapped} == others), None)
                if donor is None:
                    break
                donors[parsed[i].key_or_group] = donor
            else:
                cfg = copy_config(base, pickled=self._pickled[id(base)])
                try:
                    for group, donor in donors.items():
                        cfg[group] = donor[group]  # OmegaConf sets a copy of the node
                        cfg.hydra.runtime.choices[group] = donor.hydra.runtime.choices[group]
                    ConfigLoaderImpl._apply_overrides_to_config(
                        [o for o, f in zip(parsed, want) if f is None], cfg)
                except Exception:  # noqa: BLE001  (a value Hydra rejects: its composition says so)
                    return None
                self._assembled_parts = parts
                return self._finish(cfg, parsed, master_config)
        return None

    def _derive(self, master_config: DictConfig, overrides: list) -> DictConfig | None:
        from hydra._internal.config_loader_impl import ConfigLoaderImpl

        try:
            parsed = self._parse(overrides)
        except Exception:
            return None  # Hydra reports it
        source = self._source(master_config, parsed)
        if source is None:
            return None
        base, values = source
        cfg = copy_config(base, pickled=self._pickled[id(base)])
        try:
            ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
        except Exception:
            return None  # a value Hydra rejects: let the real composition say so
        if base is master_config:
            self.from_master += 1
        return self._finish(cfg, parsed, master_config)

    def _source(self, master_config: DictConfig, parsed: list) -> tuple[DictConfig, list] | None:
        """(the config a job is derived from, the overrides to apply to a copy of it), or None
        when the job must be composed."""
        shape = self._shape(parsed)
        if shape is None:
            return None
        values = self._master_values(master_config, parsed)
        if values is not None:
            return master_config, values
        for fixed, (base, choices, _) in self._bases.get((id(master_config), shape), {}).items():
            if self._fixed(parsed, choices) == fixed:
                return base, [o for o, f in zip(parsed, fixed) if f is None]
        return None

    def check(self, master_config: DictConfig, sweep_overrides: Sequence[str]) -> None:
        """The sweeper's legality check of one job: raises what Hydra's composition of the job
        raises (the same message), and otherwise returns nothing.

        With ``keep=True`` the job's config is made and kept for the launcher's request.  Else a
        job that would be derived is checked by applying its values to one scratch copy of the
        config it is derived from, the same copy for every job of that source (no copy a job,
        ~3 ms each): every value is a plain scalar assigned to a value node of the source, so
        the assignment is accepted or refused as on a fresh copy, whatever the job before left
        there.  A refusal, or any other job, goes through ``load_sweep_config``."""
        from hydra._internal.config_loader_impl import ConfigLoaderImpl

        overrides = list(sweep_overrides)
        if not self._keep:
            try:
                parsed = self._parse(overrides)
                source = self._source(master_config, parsed)
            except Exception:  # noqa: BLE001  (the real composition reports it)
                source = None
            if source is not None and _scalar_changes(source[0], source[1]):
                base, values = source
                scratch = self._scratch.get(id(base))
                if scratch is None:
                    scratch = self._scratch[id(base)] = copy_config(base, pickled=self._pickled[id(base)])
                try:
                    ConfigLoaderImpl._apply_overrides_to_config(values, scratch)
                    self.checked += 1
                    return
                except Exception:  # noqa: BLE001  (refused: Hydra's composition says how)
                    del self._scratch[id(base)]  # left half-assigned
        cfg = self._load(master_config, overrides)
        if self._keep:
            self._pending.setdefault((id(master_config), tuple(overrides)), []).append(cfg)

    def _master_sweeps(self, master_config: DictConfig) -> tuple[list[str], set[str]] | None:
        """(the multirun's other overrides, as the sweeper writes them into each job; the keys it
        sweeps) when its own composition can be a base, else None.  Hydra composes the master
        config with every command-line override but the sweeps, and never applies
        ``hydra.sweeper.params``: those keys keep their defaults there.  It can be a base when
        all of them are plain values (no group, no ``+``/``~``) and no group default is left
        missing (which multirun rules skip and a job's composition reports).  Worked out once
        per master config."""
        from hydra.core.override_parser.types import OverrideType

        key = id(master_config)
        if key not in self._masters:
            info = None
            try:
                choices = master_config.hydra.runtime.choices
                task = self._parser.parse_overrides(overrides=list(master_config.hydra.overrides.task))
                params = OmegaConf.select(master_config, "hydra.sweeper.params") or {}
                # as the basic sweeper reads them (BasicSweeper._parse_config)
                swept = [o for o in task if o.is_sweep_override()] + self._parser.parse_overrides(
                    overrides=[f"{k}={v}" for k, v in params.items()])
                if (not any(OmegaConf.is_missing(choices, k) for k in choices)
                        and all(o.type == OverrideType.CHANGE and o.package is None and o.key_or_group not in choices
                                for o in swept)):
                    keys = {o.key_or_group for o in swept}
                    # the line the sweeper writes for a single-valued override (split_arguments)
                    fixed = [f"{o.get_key_element()}={o.get_value_element_as_str()}" for o in task
                             if not o.is_sweep_override() and o.key_or_group not in keys]
                    if len(fixed) + len(keys) == len({o.key_or_group for o in task} | keys):  # no key twice
                        info = (fixed, keys)
                        self._pickled[key] = _picklable(master_config)
            except Exception:  # noqa: BLE001  (then the bases and Hydra's composition)
                info = None
            self._masters[key] = (master_config, info)  # (holding the config keeps its id unique)
        return self._masters[key][1]

    def _master_values(self, master_config: DictConfig, parsed: list) -> list | None:
        """The overrides that make a job of the multirun's own sweeps from the multirun's
        composition, or None: Hydra composes the master config with every override but the
        sweeps (their keys keep their defaults), so the job is that config with its values of
        the swept keys, when the job's other overrides are the multirun's own (as the sweeper
        makes every job)."""
        info = self._master_sweeps(master_config)
        if info is None:
            return None
        from hydra.core.override_parser.types import OverrideType

        fixed, swept = info
        lines = [o.input_line for o in parsed]
        values = [o for o in parsed if o.input_line not in fixed]
        if (any(line not in lines for line in fixed) or len(lines) != len(fixed) + len(values)
                or sorted(o.key_or_group for o in values) != sorted(swept)
                or any(o.is_sweep_override() or o.type != OverrideType.CHANGE or o.package is not None
                       for o in values)):
            return None
        return values

    @staticmethod
    def _finish(cfg: DictConfig, parsed: list, master_config: DictConfig) -> DictConfig:
        """The per-job fields of the Hydra node, as Hydra sets them when it composes a job."""
        from hydra._internal.config_loader_impl import get_overrides_dirname

        job = cfg.hydra.job
        cfg.hydra.overrides.task = [o.input_line for o in parsed]
        job.override_dirname = get_overrides_dirname(
            overrides=parsed,
            kv_sep=job.config.override_dirname.kv_sep,
            item_sep=job.config.override_dirname.item_sep,
            exclude_keys=job.config.override_dirname.exclude_keys,
        )
        cfg.hydra.runtime.cwd = os.getcwd()
        OmegaConf.copy_cache(from_config=master_config, to_config=cfg)
        return cfg


#: set on an error of a composition under multirun rules (the multirun's own config, before the
#: sweep picks each job's options; cli.swept_group_key_error)
MASTER = "wmr_multirun_composition"


class ModeComposition:
    """One composition instead of two at every start of ``python -m wmr_exp``.

    Before anything runs, Hydra composes the whole config once just to read ``hydra.mode``
    (``Hydra.get_mode``: multirun rules, sweep overrides not checked, missing group defaults
    skipped) and throws it away; ``Hydra.run`` or ``Hydra.multirun`` then composes the same
    overrides again (0.1-0.2 s each here).  The second composition is the first one unless the
    rules differ for these overrides, so this keeps the first and hands it over:

    * the overrides must be the same, apart from the ``hydra.mode=RUN``/``MULTIRUN`` that Hydra
      appends when the config does not set a mode (applied to the kept config as Hydra applies
      an override, and listed in ``hydra.overrides.hydra`` as Hydra lists it);
    * sweep overrides are checked by Hydra's own check for the second call's mode, so a
      refused one raises Hydra's own error;
    * a run with a missing group default (``???``, skipped under multirun rules) is composed
      again, so that Hydra reports it.

    Equality with Hydra's own compositions is checked in ``tests/test_compose_cache.py``.
    Install it with ``with ModeComposition():`` around the ``@hydra.main`` call.
    """

    def __init__(self) -> None:
        self._kept: tuple | None = None
        self.reused = 0  # second compositions saved (tests count them)

    def __enter__(self) -> "ModeComposition":
        from hydra._internal.config_loader_impl import ConfigLoaderImpl

        self._cls = ConfigLoaderImpl
        self._real = ConfigLoaderImpl.load_configuration
        mine = self

        def load_configuration(loader, config_name, overrides, run_mode, from_shell=True,
                               validate_sweep_overrides=True):
            return mine._load(loader, config_name, list(overrides), run_mode, from_shell, validate_sweep_overrides)

        ConfigLoaderImpl.load_configuration = load_configuration
        return self

    def __exit__(self, *exc) -> None:
        self._cls.load_configuration = self._real
        self._kept = None

    def _load(self, loader, config_name, overrides, run_mode, from_shell, validate):
        from hydra.types import RunMode

        try:
            return self._load_checked(loader, config_name, overrides, run_mode, from_shell, validate)
        except Exception as exc:
            if run_mode == RunMode.MULTIRUN:  # the command line's own composition under multirun rules
                with contextlib.suppress(AttributeError):
                    setattr(exc, MASTER, True)
            raise

    def _load_checked(self, loader, config_name, overrides, run_mode, from_shell, validate):
        from hydra.types import RunMode

        from .rundir import check_directories

        kept, self._kept = self._kept, None
        if kept is not None:  # the command line's own composition (Hydra.run or .multirun)
            cfg = self._reuse(kept, loader, config_name, overrides, run_mode, from_shell, validate)
            if cfg is not None:
                self.reused += 1
                check_directories(cfg, run_mode)
                return cfg
        cfg = self._real(loader, config_name=config_name, overrides=overrides, run_mode=run_mode,
                         from_shell=from_shell, validate_sweep_overrides=validate)
        if kept is not None:
            check_directories(cfg, run_mode)
        if run_mode == RunMode.MULTIRUN and not validate:  # Hydra.get_mode's composition
            self._kept = (loader, config_name, list(overrides), from_shell, cfg)
        return cfg

    @staticmethod
    def _reuse(kept, loader, config_name, overrides, run_mode, from_shell, validate):
        from hydra._internal.config_loader_impl import ConfigLoaderImpl
        from hydra.core.override_parser.overrides_parser import OverridesParser
        from hydra.types import RunMode

        k_loader, k_name, k_overrides, k_shell, cfg = kept
        if k_loader is not loader or k_name != config_name or k_shell != from_shell:
            return None
        extra = overrides[len(k_overrides):]
        if overrides[:len(k_overrides)] != k_overrides or extra not in ([], [f"hydra.mode={run_mode.name}"]):
            return None
        choices = cfg.hydra.runtime.choices
        if run_mode == RunMode.RUN and any(OmegaConf.is_missing(choices, k) for k in choices):
            return None  # skipped under multirun rules; composing again reports it
        parser = OverridesParser.create()
        if validate:
            ConfigLoaderImpl.validate_sweep_overrides_legal(
                overrides=parser.parse_overrides(overrides=overrides), run_mode=run_mode, from_shell=from_shell)
        if extra:
            parsed = parser.parse_overrides(overrides=extra)
            ConfigLoaderImpl._apply_overrides_to_config(parsed, cfg)
            cfg.hydra.overrides.hydra.append(parsed[0].input_line)
        return cfg


def defer_structured_configs() -> None:
    """Make ``ConfigStore.store`` keep a dataclass schema as it is and convert it to a config
    (``OmegaConf.structured``, 1-4 ms a schema here) when Hydra first loads it, in this process.

    Hydra converts every stored schema at once: the project's ten and those of every installed
    launcher and sweeper plugin (joblib, submitit, Optuna...), 26 schemas and ~37 ms at each
    start of ``python -m wmr_exp``, of which a run loads about half.  The node a load returns is
    the one the eager store would have made (the conversion is the same call, made later), and
    Hydra still deep-copies it at each load.  Only dataclass classes are deferred (an instance
    could be changed after it is stored); the command line installs this (``cli.own_process``),
    library callers keep Hydra's store."""
    import dataclasses

    from hydra.core.config_store import ConfigNode, ConfigStore

    if getattr(ConfigStore.store, "_deferred", False):
        return
    eager = ConfigStore.store

    class DeferredNode(ConfigNode):
        # ``node`` is made on first access and shared with the shallow copies that
        # ConfigStore.load makes (which then replace their own ``node`` with a deep copy)
        def __init__(self, name, schema, group, package, provider):  # noqa: D401
            self.name, self.group, self.package, self.provider = name, group, package, provider
            self._schema, self._made, self._own = schema, [None], None

        @property
        def node(self):
            if self._own is not None:
                return self._own
            if self._made[0] is None:
                self._made[0] = OmegaConf.structured(self._schema)
            return self._made[0]

        @node.setter
        def node(self, value):
            self._own = value

        def __deepcopy__(self, memo):
            # Hydra deep-copies the whole store at each composition (CachingConfigRepository
            # copies its delegate, sources and all); a copy made there would convert its schema
            # again, and keep the result to itself.  Nothing changes a stored node in place (a
            # load sets ``node`` on a shallow copy), so the copy can be this node.
            return self

    def store(self, name, node, group=None, package=None, provider=None):
        if not (isinstance(node, type) and dataclasses.is_dataclass(node)):
            return eager(self, name=name, node=node, group=group, package=package, provider=provider)
        cur = self.repo
        if group is not None:
            for d in group.split("/"):
                cur = cur.setdefault(d, {})
        if not name.endswith(".yaml"):
            name = f"{name}.yaml"
        cur[name] = DeferredNode(name, node, group, package, provider)

    store._deferred = True
    ConfigStore.store = store


class ConfigFileMemo:
    """Parse each YAML config file once per process instead of at every composition.

    Hydra reads and parses every YAML file a composition loads (``OmegaConf.load``, ~1.2 ms a
    file here; ~14 files a composition, Hydra's own and conf/'s) each time it composes, and a
    sweep over config groups composes once per choice (``+experiment=robustness``: 48).  This
    keeps each parse, keyed by the file's path, modification time and size (an edited file is
    read again), and hands out a copy (``copy_config``, ~0.12 ms; Hydra changes the config it
    gets).  Errors are Hydra's own: a missing file is never kept.

    ``install()`` patches the file and package config sources (``file://``, ``pkg://``) of this
    process; the command line installs it (``cli.own_process``), ``uninstall()`` restores them.
    Hydra's plugin scan executes the source modules again, making new classes, so the classes
    are patched as a config repository takes them up (``ConfigRepository.initialize_sources``)."""

    SCHEMES = ("file", "pkg")

    def __init__(self) -> None:
        self._kept: dict[tuple, Any] = {}
        self._real: dict[type, Any] = {}  # patched class -> its own load_config
        self._init_sources: Any = None
        self.parsed = 0  # files read and parsed (tests count them)

    @staticmethod
    def _stamp(source: Any, config_path: str) -> tuple | None:
        """(the file the source would read, its mtime and size), or None (then no memo)."""
        name = source._normalize_file_name(config_path)
        try:
            if source.scheme() == "file":
                path = os.path.realpath(os.path.join(source.path, name))
            else:  # a package's file: kept only where it is a plain file on disk
                from importlib import resources
                from pathlib import Path

                res = resources.files(source.path).joinpath(name)
                if not isinstance(res, Path):
                    return None
                path = str(res)
            st = os.stat(path)
        except Exception:  # noqa: BLE001  (missing or unreadable: Hydra's own load reports it)
            return None
        return (source.scheme(), source.path, source.provider, path, st.st_mtime_ns, st.st_size)

    def _patch(self, cls: type) -> None:
        import dataclasses

        if cls in self._real or cls.scheme() not in self.SCHEMES:
            return
        real = self._real[cls] = cls.load_config
        memo = self

        def load_config(source, config_path):
            key = memo._stamp(source, config_path)
            kept = memo._kept.get(key) if key is not None else None
            if kept is None:
                ret = real(source, config_path)
                memo.parsed += 1
                if key is not None:
                    memo._kept[key] = dataclasses.replace(ret, config=copy_config(ret.config), header=dict(ret.header))
                return ret
            return dataclasses.replace(kept, config=copy_config(kept.config), header=dict(kept.header))

        cls.load_config = load_config

    def install(self) -> "ConfigFileMemo":
        from hydra._internal.config_repository import ConfigRepository
        from hydra._internal.sources_registry import SourcesRegistry

        if self._init_sources is None:
            real = self._init_sources = ConfigRepository.initialize_sources
            memo = self

            def initialize_sources(repo, config_search_path):
                real(repo, config_search_path)
                for source in repo.sources:
                    memo._patch(type(source))

            ConfigRepository.initialize_sources = initialize_sources
        for cls in list(SourcesRegistry.instance().types.values()):
            self._patch(cls)
        return self

    def uninstall(self) -> None:
        from hydra._internal.config_repository import ConfigRepository

        for cls, real in self._real.items():
            cls.load_config = real
        self._real.clear()
        if self._init_sources is not None:
            ConfigRepository.initialize_sources = self._init_sources
            self._init_sources = None
