"""The command line's error contract around the Hydra entry point.

Hydra prints its own multi-line report for a bad override and exits with status 1; a run that
raises is reported with a stack trace.  Researchers launch thousands of runs unattended, so the
command line answers instead with one line and a status that says what happened:

  0    the run (or every run of a multirun) finished: status ``ok`` or ``diverged`` in summary.json
  1    a run failed (an internal error: the stack trace is printed; or the run directory could
       not be written: one line)
  2    bad input: a wrong type, an unknown key or option, a value outside its range, an
       unparsable override (one line naming the key, the value and what is allowed)
  130  interrupted by SIGINT (Ctrl-C), 143 by SIGTERM: the run directory is finalized, status
       ``interrupted``

``WMR_EXP_DEBUG=1``, ``HYDRA_FULL_ERROR=1`` or the override ``hydra.verbose=true`` add the stack
trace to every error.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import signal
import sys
import threading
import traceback
from pathlib import Path

from . import interrupts
from .interrupts import Interrupted

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
PROG = "wmr_exp"


class Refused(BaseException):
    """A config error of a single run, carried past Hydra's job runner (which catches every
    ``Exception`` and prints a report of its own) to :func:`run_cli`."""

    def __init__(self, error: Exception):
        super().__init__(str(error))
        self.error = error


class Stopped(Exception):
    """A sweep stopped for a reason its message says in full (a launcher's timeout): one line
    and exit status 1, no stack trace."""


@contextlib.contextmanager
def refusals():
    """Around the task function: in a single run, a config error ends the program with one line;
    in a multirun it stays an ordinary job failure (the other jobs go on)."""
    from .validate import ConfigError

    if _received is not None and _cli_pid == os.getpid():
        # a signal whose Interrupted Python dropped (raised in a weakref callback or a __del__
        # during a composition between jobs: "Exception ignored in ..."): the next job stops
        raise Interrupted(_received)
    try:
        yield
    except ConfigError as exc:
        if _hydra_mode() == "RUN":
            raise Refused(exc) from exc
        raise
    except Interrupted:
        # In a worker process (joblib), an interrupted job ends normally: its run directory is
        # finalized, and the launcher then waits for the other workers to finalize theirs
        # instead of killing them (the parent process exits with the signal's status).
        if _cli_pid == os.getpid():
            raise


def _hydra_mode() -> str | None:
    try:
        from hydra.core.hydra_config import HydraConfig

        mode = HydraConfig.get().mode
        return str(getattr(mode, "name", mode))
    except Exception:
        return None


def verbose(argv: list[str]) -> bool:
    """Did the user ask for stack traces?"""
    if os.environ.get("WMR_EXP_DEBUG", "").strip() not in ("", "0") or os.environ.get("HYDRA_FULL_ERROR") == "1":
        return True
    for a in argv:
        m = re.fullmatch(r"\+*hydra\.verbose=(.*)", a)
        if m and m.group(1).strip().lower() not in ("false", "null", "[]", "", "0"):
            return True
    return False


def _first(text: str) -> str:
    """The first line of a message; a line that ends with a colon goes on with the next one
    (Hydra's "... raised while composing config:" is followed by what went wrong)."""
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    if len(lines) > 1 and lines[0].endswith(":"):
        return f"{lines[0]} {lines[1]}"
    return lines[0] if lines else ""


#: A preset of group experiment without its package line lands under the key `experiment`.
_PRESET = re.compile(r"In 'experiment/([^']+)': .*(Key 'experiment' not in|@experiment\.)")


def one_line(exc: BaseException) -> str:
    """One line naming the key, the bad value and what is allowed, for a config error."""
    line = _one_line(exc)
    m = _PRESET.search(line)
    if m:
        line += (f" (an experiment preset is global: experiment/{m.group(1)}.yaml must start with the line "
                 f"'# @package _global_', as conf/experiment/*.yaml do)")
    return line


#: group schema chosen as if it were an option group (``schema=pd`` or ``+schema=pd``)
_SCHEMA = re.compile(r"^In 'schema/([^']+)'|^Could not override 'schema'\.()")
_SCHEMA_USERS = ("controller", "disturbance", "logging", "plant", "sim", "trajectory")


def _one_line(exc: BaseException) -> str:
    from hydra.errors import ConfigCompositionException, MissingConfigException, OverrideParseException
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException

    from .validate import ConfigError, allowed, unknown_key

    if isinstance(exc, ConfigError):
        return str(exc)
    yaml_error = _yaml_error(exc)
    if yaml_error is not None:
        return yaml_error
    if isinstance(exc, MissingConfigException):
        text = str(exc)
        head = _first(text).removeprefix("In 'base_config': ")  # Hydra's name for the primary config
        m = re.search(r"Available options in '([^']*)':\n((?:\t.*\n?)*)", text)
        if m:
            opts = [o.strip() for o in m.group(2).splitlines() if o.strip()]
            return f"{head}; available options in '{m.group(1)}': {', '.join(opts)}"
        return head
    if type(exc).__name__ == "InstantiationException" and exc.__cause__ is not None:
        return _first(str(exc.__cause__))  # e.g. a launcher's own check of its settings
    if isinstance(exc, OverrideParseException):
        return f"cannot parse override {exc.override!r}: {_first(str(exc))} (grammar: https://hydra.cc/docs/advanced/override_grammar/basic/)"
    m = re.match(r"Ambiguous value for argument '([^=']+)=(.*)'", _first(str(exc)))
    if m:  # Hydra's three remedies, on one line: the first is what a forgotten -m needs
        from .app import CONF_DIR

        key, value = m.groups()
        line = (f"{key}={value}: a comma-separated value is a sweep, which needs -m (--multirun): "
                f"python -m wmr_exp -m {key}={value} ...")
        if os.path.isdir(os.path.join(str(CONF_DIR), key.lstrip("+~"))):  # a config group: one option a run
            return line
        return f"{line}; a list is {key}=[{value}], a string {key}='{value}'"
    m = _SCHEMA.search(_first(str(exc)))
    if m:  # Hydra offered +schema=NAME, which fails on a key the config does not have
        return (f"schema{'=' + m.group(1) if m.group(1) else ''}: group schema holds the typed schemas that the options of the "
                f"other groups build on; it is not a choice; allowed: an option of {', '.join(_SCHEMA_USERS)} "
                f"(python -m wmr_exp --help lists them)")
    m = re.match(r"Could not override '([^']+)'\. No match in the defaults list\.", _first(str(exc)))
    if m and _group_options(m.group(1)):  # a group no option of which is chosen by default
        group = m.group(1)
        return (f"{_first(str(exc))} Group {group} has no default option: add one with a +, "
                f"+{group}=NAME; available options in '{group}': {', '.join(_group_options(group))}")
    cause = exc.__cause__ if isinstance(exc, ConfigCompositionException) else exc
    if isinstance(cause, OmegaConfBaseException):
        full_key = getattr(cause, "full_key", None) or ""
        object_type = getattr(getattr(cause, "object_type", None), "__name__", "")
        if isinstance(cause, (ConfigAttributeError, ConfigKeyError)) and "not in" in str(cause):
            return unknown_key(full_key, object_type).message
        msg = _first(getattr(cause, "msg", None) or str(cause))
        override = ""
        if isinstance(exc, ConfigCompositionException):
            m = re.match(r"Error merging override (.*)", _first(str(exc)))
            override = f" (override {m.group(1)})" if m else ""
            key = m.group(1).split("=", 1)[0].lstrip("+~") if m else ""
            # OmegaConf reads `a.b.c=1` on a value `a.b` as assigning a dict to it
            if full_key and key.startswith(full_key + ".") and "dict" in msg:
                return f"{full_key} is a single value, it has no key {key[len(full_key) + 1:]!r}{override}"
            if full_key and "is not a ListConfig" in msg:
                return f"{full_key}: takes a list in brackets, shaped as its default in --help (a sweep over " \
                       f"lists: -m '{full_key}=[..],[..]'){override}"
        m = re.search(r"Missing mandatory value: ([\w.]+)|Interpolation key '([\w.]+)' not found", msg)
        if m and full_key in ("hydra.run.dir", "hydra.sweep.dir", "hydra.sweep.subdir"):
            # the directory's pattern is only where the missing value shows first (~controller)
            key = m.group(1) or m.group(2)
            group = key.split(".")[0]
            options = _group_options(group)
            fix = (f"set it ({key}=...) or choose an option of '{group}': {', '.join(options)}" if options
                   else f"a value ({key}=...)")
            return f"{key} has no value (the {full_key} pattern names the run by it); {fix}"
        if not full_key:
            return f"{msg}{override}"
        # a value of the wrong type (plant.m=abc): what the key takes, as the validation says it
        takes = "true or false" if "valid bool" in msg else allowed(re.sub(r"\[\d+\]$", "", full_key))
        return f"{full_key}: {msg}{override}" + (f"; allowed: {takes}" if takes and "allowed" not in msg else "")
    return _first(str(exc)) or type(exc).__name__


def group_choice_error(exc: BaseException, argv: list[str]) -> str | None:
    """The one line for bad input that Hydra raises as a bare ValueError: a config group given a
    value that is not an option name (``controller=5``, no key named), or ``-m`` with ``--cfg``
    or ``--info``; None for any other error."""
    if isinstance(exc, ValueError) and str(exc).startswith("Only one of --run, --multirun"):
        return (f"{_first(str(exc))}: --cfg and --info show one job's config; drop -m (the sweep's "
                "settings, e.g. a launcher's, compose the same without it)")
    if not (isinstance(exc, ValueError) and str(exc).startswith("Config group override must be a string")):
        return None
    from hydra.core.override_parser.overrides_parser import OverridesParser

    bad = []
    for arg in argv:
        try:
            (o,) = OverridesParser.create().parse_overrides([arg])
        except Exception:  # noqa: BLE001  (not an override: a flag, or Hydra's own error elsewhere)
            continue
        options = _group_options(o.key_or_group)
        if not options:
            continue
        values = list(o.sweep_iterator()) if o.is_sweep_override() else [o.value()]
        if any(not isinstance(v, (str, list)) for v in values):
            bad.append(f"{arg}: a config group takes an option's name, not a number; available options in "
                       f"'{o.key_or_group}': {', '.join(options)}")
    return "; ".join(bad) if bad else _first(str(exc))


def _forget_hydra_job() -> None:
    """Hydra leaves its last job's config set when the call returns: a later ``run(cfg)`` in the
    same process (a notebook, a test) took itself for that job and looked for its directory."""
    from hydra.core.hydra_config import HydraConfig

    HydraConfig.instance().cfg = None


def _name_too_long(exc: OSError) -> str:
    """One line for a run directory whose name the file system refuses (a sweep over long
    values names each job's directory after them: ``hydra.job.override_dirname``)."""
    path = os.fsdecode(exc.filename or "")
    name = max(path.split(os.sep), key=len, default="")
    shown = name if len(name) <= 60 else f"{name[:40]}…{name[-12:]}"
    return (f"a run directory's name is {len(os.fsencode(name))} bytes long ({shown}); allowed: names the file "
            f"system takes (at most {name_max(path)} bytes): shorten the values that name it, or choose the "
            f"directory with hydra.run.dir or hydra.sweep.subdir (e.g. 'hydra.sweep.subdir=${{hydra.job.num}}')")


def name_max(path: str) -> int:
    head = path
    while head and not os.path.isdir(head):
        head = os.path.dirname(head)
    try:
        return os.pathconf(head or ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def group_list_error(argv: list[str], exc: BaseException) -> str | None:
    """The one line for ``controller=[pd,lqr]``: Hydra merges the options of a list into one
    config, which two options of most groups never make (its message was the merge error of two
    schemas, with a dump of one of them); None for any other error (``+ablation=[a,b]`` merges)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    if "Merge error" not in str(exc):
        return None
    for arg in argv:
        try:
            (o,) = OverridesParser.create().parse_overrides([arg])
        except Exception:  # noqa: BLE001  (a flag, or Hydra's own error elsewhere)
            continue
        if o.is_sweep_override() or not isinstance(o.value(), list) or len(o.value()) < 2:
            continue
        options = _group_options(o.key_or_group)
        if options:
            return (f"{arg}: a config group takes one option (Hydra would merge the listed options into one "
                    f"config, and two of '{o.key_or_group}' do not merge); allowed: one of {', '.join(options)}; "
                    f"to run each, sweep them: -m {o.key_or_group}={','.join(str(v) for v in o.value())}")
    return None


def swept_group_key_error(argv: list[str], exc: BaseException) -> str | None:
    """The one line for ``-m controller=pd,pd_tuned controller.kp=[1,1]``: Hydra composes the
    multirun's own config with the default option of a swept group (the sweep picks each job's
    later), so a key that swept options have and the default lacks was refused with the
    default's keys, as if it were a typo.  ``++key=value`` sets it in every job, whose own keys
    are then checked.  Only for that composition's error (``compose_cache.MASTER``), and only
    where every swept option's keys are known and some have the key; None otherwise (a typo
    keeps its "did you mean")."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from .compose_cache import MASTER

    if not getattr(exc, MASTER, False) or not ({"-m", "--multirun"} & set(argv) or "hydra.mode=MULTIRUN" in argv):
        return None
    m = re.match(r"([\w.]+): unknown key", one_line(exc))
    if m is None or m.group(1).count(".") != 1:
        return None
    key = m.group(1)
    group, leaf = key.split(".")
    parsed = []
    for arg in argv:
        try:
            parsed.extend((arg, o) for o in OverridesParser.create().parse_overrides([arg]))
        except Exception:  # noqa: BLE001  (a flag, or Hydra's own error elsewhere)
            continue
    sweep = next(((arg, o) for arg, o in parsed if o.key_or_group == group and o.is_sweep_override()), None)
    given = next((arg for arg, o in parsed if o.key_or_group == key and not o.is_sweep_override()
                  and not arg.startswith("+")), None)
    if sweep is None or given is None:
        return None
    try:
        options = [str(v) for v in sweep[1].sweep_string_iterator()]
    except Exception:  # noqa: BLE001  (glob(...), range(...): not a list of options)
        return None
    keys = {option: _option_keys(group, option, argv) for option in options}
    if any(k is None for k in keys.values()):
        return None
    having = [o for o in options if leaf in keys[o]]
    if not having:  # a typo: suggested from, and listed with, the keys of the options swept
        import difflib

        union = sorted(set().union(*keys.values()) - {"defaults"})
        close = difflib.get_close_matches(leaf, union, n=1)
        hint = f" (did you mean {group}.{close[0]}?)" if close else ""
        return (f"{key}: unknown key{hint}; allowed: a key of {group} {', '.join(options)} (the options the sweep "
                f"{sweep[0]} picks): {', '.join(union)}")
    lacking = [o for o in options if leaf not in keys[o]]
    return (f"{key}: a key of {group} {', '.join(having)} but not of the default {group} option, which Hydra composes "
            f"before the sweep {sweep[0]} picks each job's; ++{given} sets it in every job"
            + (f" (the jobs of {', '.join(lacking)}, without the key, are then refused)" if lacking else ""))


def _option_keys(group: str, option: str, argv: list[str]) -> set[str] | None:
    """The top-level keys of a group's option (its schema's fields and its files' own keys),
    from conf/ and the command line's --config-dir; None where they cannot be told."""
    from .app import CONF_DIR
    from .validate import fields_of, option_chain

    dirs = [b for a, b in zip(argv, argv[1:]) if a in ("--config-dir", "-cd")]
    dirs += [a.split("=", 1)[1] for a in argv if a.startswith("--config-dir=")]
    chain = option_chain(group, option, [Path(str(CONF_DIR)), *map(Path, dirs)])
    if chain is None or chain[0] is None:
        return None
    return set(fields_of(chain[0]) or []) | set(chain[1])


def _group_options(group: str) -> list[str]:
    """The options of a config group: its YAML files under conf/ and its ConfigStore entries."""
    from pathlib import Path

    from hydra.core.config_store import ConfigStore

    from .app import CONF_DIR

    names = {p.stem for p in (Path(CONF_DIR) / group).glob("*.yaml")} if group else set()
    node = ConfigStore.instance().repo
    for part in group.split("/"):
        node = node.get(part) if isinstance(node, dict) else None
    if isinstance(node, dict):
        names |= {k[:-len(".yaml")] for k, v in node.items() if k.endswith(".yaml")}
    return sorted(names)


def _yaml_error(exc: BaseException) -> str | None:
    """A config file that is not YAML (a user's option or preset: a bracket left open, a tab):
    where and what, on one line."""
    import yaml

    err = next((e for e in (exc, exc.__cause__, exc.__context__) if isinstance(e, yaml.YAMLError)), None)
    if err is None:
        return None
    mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
    what = "; ".join(str(t) for t in (getattr(err, "context", None), getattr(err, "problem", None)) if t) or _first(str(err))
    where = f"{mark.name}, line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "a config file"
    return f"{where}: not valid YAML: {what}"


def _usage_errors() -> tuple[type[BaseException], ...]:
    import yaml
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from .validate import ConfigError

    return (ConfigError, HydraException, OmegaConfBaseException, yaml.YAMLError)


def _children() -> list[int]:
    """Process ids of this process's children (Linux /proc; empty elsewhere)."""
    pids: list[int] = []
    try:
        for task in os.scandir(f"/proc/{os.getpid()}/task"):
            with open(os.path.join(task.path, "children")) as f:
                pids += [int(p) for p in f.read().split()]
    except OSError:
        return []
    return pids


_forwarded: int | None = None  # the signal passed on to worker processes
_received: int | None = None  # the signal _raise_interrupted raised as Interrupted
_cli_pid: int | None = None  # the process that runs run_cli (a job anywhere else is a worker's)


def _raise_interrupted(signum, frame):
    """SIGINT/SIGTERM outside a run.  With worker processes (a joblib multirun) the first one is
    passed on to them: their runs finalize as interrupted and their queued jobs do not start,
    and the program exits with the signal's status once they are done.  Without workers, or
    on a second signal, the program stops here."""
    global _forwarded, _received
    children = _children()
    if children and _forwarded is None:
        _forwarded = signum
        interrupts.between_runs(signum, frame)  # work of this process's own stops (interrupts.stopped)
        for pid in children:
            with contextlib.suppress(OSError):
                # Ctrl-C reaches the whole process group by itself: a second SIGINT would land
                # in the children's own handling of the first (submitit's cleanup printed
                # KeyboardInterrupt tracebacks); SIGTERM usually comes to this process alone
                if signum != signal.SIGINT or os.getpgid(pid) != os.getpgrp():
                    os.kill(pid, signum)
        return
    _received = signum  # kept: where Python drops the exception, the next job raises it again
    raise Interrupted(signum)


def signalled() -> int | None:
    """The signal this command line passed on to its workers, if one came (run_cli then exits
    with its status once they are done)."""
    return _forwarded if os.getpid() == _cli_pid else None


def _say(kind: str, text: str) -> None:
    sys.stderr.write(f"{PROG}: {kind}: {text}\n")
    sys.stderr.flush()


#: first-generation threshold of the garbage collector in a command-line process (Python's
#: default is 700)
GC_GEN0 = 10_000


def own_process() -> None:
    """Garbage-collector settings for a process that is the command line (``python -m wmr_exp``,
    ``wmr-exp``), not for a library caller.  Hydra's compositions allocate millions of small
    objects, so with the default thresholds the collector runs thousands of times, each older-
    generation pass walking every object numba, pandas and Hydra hold; and at exit the
    interpreter collects the whole heap once more although the process is ending.  A larger
    first generation and a frozen heap at exit (gc.freeze: the last collection skips it)
    measured 2.1 s instead of 3.4 s (median CPU 2.4 vs 3.7 s) for the paper run here.  Garbage
    cycles are still collected, in larger and rarer passes.  Structured-config schemas are
    converted when Hydra loads them (:func:`compose_cache.defer_structured_configs`), and each
    YAML file is parsed once (:class:`compose_cache.ConfigFileMemo`)."""
    import atexit
    import gc

    from .compose_cache import ConfigFileMemo, defer_structured_configs

    gc.set_threshold(GC_GEN0, 20, 20)
    atexit.register(gc.freeze)
    defer_structured_configs()  # before the project's and the plugins' schemas are stored
    ConfigFileMemo().install()


def run_cli(hydra_main, argv: list[str] | None = None) -> None:
    """Call a ``@hydra.main`` function; map every outcome to one line and an exit status."""
    global _cli_pid, _forwarded, _received
    _cli_pid, _forwarded, _received = os.getpid(), None, None
    argv = sys.argv[1:] if argv is None else argv
    debug = verbose(argv)
    previous = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra re-raises instead of printing its own report
    # SIGINT/SIGTERM outside a run (Hydra starting, between the jobs of a multirun, the process
    # waiting for joblib workers): see _raise_interrupted.  Inside a run, run()'s guard acts.
    previous_handlers = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            previous_handlers[s] = signal.signal(s, _raise_interrupted)
    code = EXIT_OK
    try:
        from .compose_cache import ModeComposition

        with ModeComposition():  # Hydra's mode check and its run share one composition
            hydra_main()
        if _received is not None:  # raised where Python dropped it, after the last job began
            raise Interrupted(_received)
        if _forwarded is not None:
            _say("interrupted", f"by {signal.Signals(_forwarded).name}: the runs in progress ended (status "
                                "interrupted, or their own where the signal came as they finished), the jobs "
                                "not started were skipped")
            code = 128 + _forwarded
    except SystemExit:
        raise
    except Interrupted as exc:
        if exc.context:
            where = exc.context
        elif exc.t is None:
            where = " (no run was in progress in this process)"
        elif exc.status == "interrupted":
            where = "; the run directory is finalized (status interrupted)"
        else:  # the signal came once the run was complete: written as usual
            where = f"; the run had finished and is written (status {exc.status})"
        _say("interrupted", exc.describe() + where)
        code = exc.exit_code
    except KeyboardInterrupt:
        _say("interrupted", "by SIGINT before a run started; nothing was written")
        code = 128 + 2
    except Refused as refused:
        if debug:
            traceback.print_exception(refused.error)
        _say("error", one_line(refused.error))
        code = EXIT_USAGE
    except _usage_errors() as exc:
        if debug:
            traceback.print_exception(exc)
        _say("error", group_list_error(argv, exc) or swept_group_key_error(argv, exc) or one_line(exc))
        code = EXIT_USAGE
    except Stopped as exc:
        if debug:
            traceback.print_exception(exc)
        _say("error", _first(str(exc)))
        code = EXIT_FAILED
    except BrokenPipeError:
        # the reader of stdout went away (python -m wmr_exp --help | head): nothing to say to
        # it; stdout goes to /dev/null so the interpreter's own flush at exit fails no more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = EXIT_FAILED
    except OSError as exc:
        if debug:
            traceback.print_exception(exc)
        if exc.errno == errno.ENAMETOOLONG:  # bad input: the names come from the overrides
            _say("error", _name_too_long(exc))
            code = EXIT_USAGE
        else:
            _say("error", f"{exc} (the run directory could not be written)")
            code = EXIT_FAILED
    except Exception as exc:
        msg = group_choice_error(exc, argv)
        if msg is not None:  # bad input that Hydra reports as a bare ValueError
            if debug:
                traceback.print_exception(exc)
            _say("error", msg)
            code = EXIT_USAGE
        else:  # a bug: the trace is what a report needs
            traceback.print_exception(exc)
            where = getattr(exc, "wmr_summary", None)
            said = f"{where} records it" if where else "no run recorded it; the trace above has the details"
            _say("error", f"run failed: {type(exc).__name__}: {_first(str(exc))} ({said})")
            code = EXIT_FAILED
    finally:
        # only modules already loaded: an interrupt may have cut an import short (numpy's cannot
        # be imported a second time in a process), and what they clean up exists only if they are
        rundir, progress = sys.modules.get(f"{__package__}.rundir"), sys.modules.get(f"{__package__}.progress")
        if rundir is not None:
            rundir.release_reserved()  # a timestamped directory reserved for a command that wrote nothing
        if progress is not None:
            progress.stop_all()  # a sweep refused after it started left its progress line running (in process)
        _forget_hydra_job()
        for s, h in previous_handlers.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        if previous is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = previous
    sys.exit(code)
