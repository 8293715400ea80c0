"""Checkpoint and restart: a run's complete state in ``<out>/checkpoint/``, and a run continued from it.

A checkpoint holds
* ``state_<rank>.npz``, one per rank: that rank's rows of the state vector (T - T0, or the specific
  enthalpy h of a temperature-dependent material) with the global id of every row (``ids``, ``u``),
  written by the rank itself (no rank holds the whole state);
* ``meta.json``: the stepper's bookkeeping (stepping.Stepper.snapshot: t, step count, the TS's next
  time step, the energy audit's deposited, boundary and state-term energies and the powers at the
  step's start, the solver counts), the output time not yet reached, why it was written, and what
  identifies the run: the resolved scene (with the case, the --set values and the scene file's
  text), the number of ranks, ts_type and dt, the PETSc options, the run's options and the code
  version (git commit);
* ``observers_<rank>.pkl``: each rank's observers' accumulated state, taken generically: the attributes
  that changed since the observer was made (compared by a digest of their pickle), and ``state()`` of
  an observer that names its ``state_attrs`` (observers.Observer), so histories, CSV rows and pvd
  entries come back without this module knowing any observer.

Every rank writes its pieces into ``.checkpoint.tmp/`` (the output folder is shared by the ranks, as
for the final state's pieces, merge.py); after a barrier rank 0 writes meta.json last, everything
fsync'ed, and renames the folder into place
(the previous checkpoint moves to ``.checkpoint.old/`` for that instant and is removed after).  A
reader takes the newest complete one of the three, so a run killed at any moment leaves one.

A checkpoint does not change the run: it is taken at the first step boundary at or after each
multiple of ``--checkpoint-every`` (none at the end), from the stepper's after-step hook, and the
steps are not bent to land on it.  The TS's internal history is not saved (PETSc keeps it out of
reach): a restart restarts it (TSRestartStep), which changes nothing for the one-step schemes (euler,
beuler, cn: the restarted run is bitwise the uninterrupted one), restarts bdf's history (its start-up
as at t = 0) and recomputes rk's reused (FSAL) first stage; the README gives the differences measured.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import shutil
import time
from importlib import metadata
from pathlib import Path

import numpy as np
from petsc4py import PETSc

from .errors import SceneError

NAME, TMP, OLD = "checkpoint", ".checkpoint.tmp", ".checkpoint.old"
FORMAT = 1
FILES = ("meta.json",)       # written last, after every rank's pieces: its presence marks completion


def _pieces(rank: int) -> tuple:
    return f"state_{rank:05d}.npz", f"observers_{rank:05d}.pkl"


# ---------------------------------------------------------------------------------------------
# What identifies a run.

def code_version() -> dict:
    """The package version and, in a git checkout, the commit (read from .git, no subprocess: this
    runs inside MPI processes)."""
    out = {"package": None, "git": None}
    try:
        out["package"] = metadata.version("sphpetsc")
    except metadata.PackageNotFoundError:
        pass
    git = Path(__file__).resolve().parent.parent / ".git"
    try:
        if git.is_file():                                  # a worktree: "gitdir: <path>"
            git = Path(git.read_text().split(":", 1)[1].strip())
        head = (git / "HEAD").read_text().strip()
        if head.startswith("ref: "):
            ref = head[5:]
            common = git
            if (git / "commondir").exists():
                common = (git / (git / "commondir").read_text().strip()).resolve()
            for where in (git, common):
                if (where / ref).exists():
                    head = (where / ref).read_text().strip()
                    break
            else:
                packed = common / "packed-refs"
                head = next((ln.split()[0] for ln in packed.read_text().splitlines()
                             if ln.endswith(" " + ref)), None) if packed.exists() else None
        out["git"] = head
    except (OSError, IndexError):
        pass
    return out


def _plain(value):
    """JSON's view of a value (what a comparison of scenes sees)."""
    return json.loads(json.dumps(value, default=str))


def describe_run(scene, sim, command: dict | None) -> dict:
    """The identity of a run, as a checkpoint records it.  ``command``: how it was asked for (case,
    the --set values, the run's options); None for a caller other than the command line."""
    command = dict(command or {})
    text = None
    try:
        text = Path(scene.source).read_text()
    except (OSError, TypeError, ValueError):
        pass
    return {"format": FORMAT, "case": command.get("case", scene.source), "sets": list(command.get("sets", [])),
            "source": scene.source, "scene_text": text, "scene": _plain(scene.to_dict()),
            "ranks": sim.comm.size, "n_global": int(sim.layout.n_global), "ts_type": sim.stepper.ts_type,
            "dt": sim.dt, "petsc_options": PETSc.Options().getAll(), "code": code_version(),
            "run_options": command.get("run_options", {})}


def first_difference(a, b, path="") -> str | None:
    """The first dotted key at which two plain values differ, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in list(a) + [k for k in b if k not in a]:
            sub = f"{path}.{key}" if path else str(key)
            if key not in a or key not in b:
                return sub
            if (found := first_difference(a[key], b[key], sub)) is not None:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            if (found := first_difference(x, y, f"{path}[{i}]")) is not None:
                return found
        return None
    return None if a == b else (path or "(the scene)")


def _at(doc, dotted: str):
    cur = doc
    for part in dotted.replace("[", ".[").split("."):
        if not part:
            continue
        try:
            cur = cur[int(part[1:-1])] if part.startswith("[") else cur[part]
        except (KeyError, IndexError, TypeError, ValueError):
            return "(absent)"
    return cur


# ---------------------------------------------------------------------------------------------
# The observers' state, generically.

def _digest(value):
    """(digest, pickle) of a value, (None, None) when it does not pickle (a callable, a handle)."""
    try:
        data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:          # noqa: BLE001 -- anything unpicklable is not state we can keep
        return None, None
    return hashlib.blake2b(data, digest_size=20).digest(), data


def _attributes(obj) -> dict:
    try:
        return dict(vars(obj))
    except TypeError:
        return {}


def _declares_state(obs) -> bool:
    """Whether an observer says what its state is (observers.Observer: state_attrs, state(), restore())."""
    return bool(getattr(type(obs), "state_attrs", ())) and callable(getattr(obs, "state", None)) \
        and callable(getattr(obs, "restore", None))


class ObserverStates:
    """This rank's observers as they were made, so a checkpoint keeps what a run accumulated: each
    attribute whose pickle changed (or that appeared) since (a digest of each is kept from now), and
    the ``state()`` of an observer that declares one."""

    def __init__(self, observers):
        self.observers = list(observers)
        self.baseline = [{name: _digest(v)[0] for name, v in _attributes(o).items()} for o in self.observers]

    def capture(self) -> list:
        """[(class name, {attribute: pickle}, pickle of state() or None)], one per observer."""
        out = []
        for obs, base in zip(self.observers, self.baseline):
            changed = {}
            for attr, value in _attributes(obs).items():
                digest, data = _digest(value)
                if digest is not None and digest != base.get(attr):
                    changed[attr] = data
            declared = pickle.dumps(obs.state(), protocol=pickle.HIGHEST_PROTOCOL) if _declares_state(obs) else None
            out.append((type(obs).__qualname__, changed, declared))
        return out


def restore_observers(observers, saved: list) -> list:
    """Give the observers of the same class and occurrence their saved state; returns the classes
    saved that this run does not have (e.g. FieldFiles after --no-fields)."""
    seen, mine = {}, {}
    for obs in observers:
        name = type(obs).__qualname__
        mine[(name, seen.get(name, 0))] = obs
        seen[name] = seen.get(name, 0) + 1
    seen, missing = {}, []
    for name, changed, declared in saved:
        key = (name, seen.get(name, 0))
        seen[name] = seen.get(name, 0) + 1
        obs = mine.get(key)
        if obs is None:
            if changed or declared is not None:
                missing.append(name)              # (one that had accumulated nothing is no loss)
            continue
        for attr, value in changed.items():
            setattr(obs, attr, pickle.loads(value))
        if declared is not None and _declares_state(obs):
            obs.restore(pickle.loads(declared))
    return missing


# ---------------------------------------------------------------------------------------------
# Writing.

def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_piece(tmp: Path, rank: int, ids, u, observers) -> None:
    """This rank's rows and observers into the temporary folder."""
    state, obs = _pieces(rank)
    with open(tmp / state, "wb") as f:
        np.savez(f, ids=ids, u=u)
        f.flush()
        os.fsync(f.fileno())
    with open(tmp / obs, "wb") as f:
        pickle.dump(observers, f, protocol=pickle.HIGHEST_PROTOCOL)
        f.flush()
        os.fsync(f.fileno())


def _seal_folder(out_dir: Path, meta: dict) -> Path:
    """Rank 0, once every piece is in .checkpoint.tmp: meta.json last, then rename it into place."""
    tmp, final, old = out_dir / TMP, out_dir / NAME, out_dir / OLD
    with open(tmp / "meta.json", "w") as f:
        f.write(json.dumps(meta, indent=1) + "\n")
        f.flush()
        os.fsync(f.fileno())
    _fsync(tmp)
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        os.rename(final, old)
    os.rename(tmp, final)
    _fsync(out_dir)
    shutil.rmtree(old, ignore_errors=True)
    return final


class Checkpoints:
    """A run's checkpoints into ``out_dir``: every ``every_tau`` (None: only on a stop) and when the
    run stops (SIGTERM, a guard, a failed step).  Made before the march (the observers' baseline) and
    attached to the stepper by it."""

    def __init__(self, sim, observers, out_dir, identity: dict, every_tau=None, say=print, restart=None):
        self.sim, self.out_dir, self.say = sim, Path(out_dir), say
        self.identity = dict(identity)
        self.identity["restarts"] = ([] if restart is None else
                                     list(restart.meta.get("restarts", [])) + [restart.summary()])
        self.states = ObserverStates(observers)
        self.every = every_tau
        self.next_due = None
        self.written = None             # (step, t) of the last one written
        self._next_output = lambda: 0

    # the march's side
    def attach(self, stepper, next_output):
        self._next_output = next_output
        if self.every:
            self._schedule(stepper.state.t)
            stepper.after_step = self._after_step

    def detach(self, stepper):
        if stepper.after_step == self._after_step:
            stepper.after_step = None

    def _schedule(self, t):
        scene = self.sim.scene
        m = math.floor(scene.tau_of_time(t) / self.every * (1 + 1e-12)) + 1
        tau = m * self.every
        self.next_due = scene.time_of_tau(tau) if tau < scene.run.end_tau * (1 - 1e-9) else None

    def _after_step(self, stepper):
        if self.next_due is None or stepper.state.t < self.next_due * (1 - 1e-12):
            return
        self.write("every", stepper.u, stepper.snapshot())
        self._schedule(stepper.state.t)

    def write(self, reason: str, u, snap: dict) -> Path | None:
        """Write a checkpoint of state ``u`` with the stepper's ``snap`` (all ranks).  A failure to
        write is a warning: the run goes on (or stops as it was going to)."""
        sim, comm = self.sim, self.sim.comm
        try:
            ids = np.asarray(sim.layout.owned_ids, dtype=np.int64)
            local, captured, error = (ids, u.getArray(readonly=True).copy()), self.states.capture(), None
        except Exception as exc:          # noqa: BLE001 -- an observer's state() failing: say so, go on
            local = captured = None
            error = f"rank {comm.rank}: {type(exc).__name__}: {exc}"
        errors = [e for e in comm.allgather(error) if e]      # all ranks agree before gathering
        if errors:
            self.say(f"[sphpetsc] warning: checkpoint not written: {errors[0]}")
            return None
        tmp = self.out_dir / TMP
        error = None
        if comm.rank == 0:
            try:
                shutil.rmtree(tmp, ignore_errors=True)
                tmp.mkdir()
            except OSError as exc:
                error = f"{exc.strerror or exc} ({exc.filename or self.out_dir})"
        error = comm.bcast(error, root=0)
        if error is None:
            try:
                _write_piece(tmp, comm.rank, *local, captured)
            except OSError as exc:
                error = f"rank {comm.rank}: {exc.strerror or exc} ({exc.filename or tmp})"
            error = next((e for e in comm.allgather(error) if e), None)
        if error is None and comm.rank == 0:
            scene = sim.scene
            meta = dict(self.identity, reason=reason, written=time.strftime("%Y-%m-%d %H:%M:%S"),
                        stepper=_plain(snap), next_output=int(self._next_output()),
                        tau=scene.tau_of_time(snap["t"]), rows=int(sim.layout.n_global))
            try:
                _seal_folder(self.out_dir, meta)
            except OSError as exc:
                error = f"{exc.strerror or exc} ({exc.filename or self.out_dir})"
            except Exception as exc:      # noqa: BLE001 -- rank 0 alone: the others wait for its word
                error = f"{type(exc).__name__}: {exc}"
        error = comm.bcast(error, root=0)
        if error is not None:
            self.say(f"[sphpetsc] warning: checkpoint not written: {error}")
            return None
        self.written = (snap["step"], snap["t"])
        return self.out_dir / NAME


# ---------------------------------------------------------------------------------------------
# Reading and continuing.

def _read_meta(folder: Path) -> dict | None:
    if not all((folder / f).is_file() for f in FILES):
        return None
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) and "stepper" in meta else None


def find(out_dir: Path) -> tuple:
    """(folder, meta) of the newest complete checkpoint in a run's folder, or (None, None)."""
    found = []
    for name in (NAME, TMP, OLD):
        meta = _read_meta(Path(out_dir) / name)
        if meta is not None:
            found.append((meta["stepper"]["t"], meta["stepper"]["step"], name, meta))
    if not found:
        return None, None
    _, _, name, meta = max(found, key=lambda f: (f[0], f[1]))
    return Path(out_dir) / name, meta


class Restart:
    """A checkpoint being continued from: read on rank 0 and shared with every rank."""

    def __init__(self, out_dir: Path, folder: Path, meta: dict):
        self.out_dir, self.folder, self.meta = Path(out_dir), Path(folder), meta
        self._local = None

    @classmethod
    def open(cls, out_dir, comm) -> "Restart":
        """The newest checkpoint in ``out_dir``; SceneError (one line) when there is none."""
        found = None
        if comm.rank == 0:
            out_dir = Path(out_dir)
            if not out_dir.is_dir():
                found = f"--restart {str(out_dir)!r}: no such folder"
            else:
                folder, meta = find(out_dir)
                found = (str(folder), meta) if folder is not None else (
                    f"--restart {str(out_dir)!r}: no checkpoint in this folder (a run writes one with "
                    "--checkpoint-every, on SIGTERM or when a guard stops it)")
        found = comm.bcast(found, root=0)
        if isinstance(found, str):
            raise SceneError(found)
        folder, meta = found
        if meta.get("format") != FORMAT:
            raise SceneError(f"--restart {str(out_dir)!r}: a checkpoint of format {meta.get('format')}, "
                             f"this version reads {FORMAT}")
        return cls(out_dir, Path(folder), meta)

    # what the command line needs before the scene is loaded
    @property
    def case(self) -> str:
        return self.meta.get("case") or self.meta["source"]

    @property
    def sets(self) -> list:
        return list(self.meta.get("sets", []))

    @property
    def run_options(self) -> dict:
        return dict(self.meta.get("run_options", {}))

    def apply_petsc_options(self) -> list:
        """Put the checkpoint's PETSc options into the database where the command line gives none;
        returns them (name=value)."""
        opts, added = PETSc.Options(), []
        for name, value in (self.meta.get("petsc_options") or {}).items():
            if not opts.hasName(name):
                opts.setValue(name, value)
                added.append(f"-{name} {value}".strip())
        return added

    def check(self, scene, comm) -> None:
        """Refuse (SceneError) a checkpoint of another scene or another number of ranks."""
        key = first_difference(_plain(scene.to_dict()), self.meta["scene"])
        if key is not None:
            raise SceneError(f"--restart {str(self.out_dir)!r}: the checkpoint is of another scene: {key} = "
                             f"{_at(_plain(scene.to_dict()), key)!r} here, {_at(self.meta['scene'], key)!r} "
                             "in the checkpoint")
        if self.meta["ranks"] != comm.size:
            raise SceneError(f"--restart {str(self.out_dir)!r}: the checkpoint was written by "
                             f"{self.meta['ranks']} MPI rank(s), this run has {comm.size} "
                             f"(mpirun -n {self.meta['ranks']})")

    def summary(self) -> dict:
        st = self.meta["stepper"]
        return {"from": str(self.folder), "reason": self.meta.get("reason"), "step": st["step"], "t": st["t"],
                "tau": self.meta.get("tau"), "written": self.meta.get("written")}

    def differences(self, sim) -> list:
        """What differs from the checkpoint's run but is allowed (a restart after a guard stop may
        change the scheme or the step): one phrase each."""
        meta, out = self.meta, []
        if meta.get("ts_type") != sim.stepper.ts_type:
            out.append(f"ts_type {sim.stepper.ts_type} (the checkpoint's run: {meta.get('ts_type')})")
        if meta.get("dt") != sim.dt:
            out.append(f"dt {sim.dt:.6g} s (the checkpoint's run: {meta.get('dt'):.6g} s)")
        now, then = PETSc.Options().getAll(), meta.get("petsc_options") or {}
        said = {"ts_type"} if out and out[0].startswith("ts_type") else set()
        said |= {"ts_time_step"} if any(p.startswith("dt") for p in out) else set()
        changed = sorted(k for k in set(now) | set(then) if now.get(k) != then.get(k) and k not in said)
        if changed:
            out.append("PETSc options " + ", ".join(f"-{k}" for k in changed))
        code = code_version()
        if (meta.get("code") or {}).get("git") != code.get("git"):
            out.append(f"code {code.get('git') or '?'} (the checkpoint's: {(meta.get('code') or {}).get('git') or '?'})")
        return out

    def load(self, sim, observers, say) -> None:
        """Read the state and the observers' states (rank 0) and hand each rank its part; check
        that the rows hold the same particles.  Collective."""
        comm = sim.comm
        ranks = self.meta.get("ranks")
        if ranks != comm.size or self.meta.get("rows", sim.layout.n_global) != sim.layout.n_global:
            raise SceneError(f"--restart {str(self.out_dir)!r}: the checkpoint holds {self.meta.get('rows')} rows on "
                             f"{ranks} rank(s), this run {sim.layout.n_global} on {comm.size}")
        error = None
        state, obs_file = _pieces(comm.rank)
        try:
            with np.load(self.folder / state) as data:
                ids, u = data["ids"], data["u"]
            with open(self.folder / obs_file, "rb") as f:
                mine = pickle.load(f)
        except (OSError, ValueError, KeyError, pickle.UnpicklingError, EOFError) as exc:
            error = f"--restart {str(self.out_dir)!r}: the checkpoint cannot be read ({exc})"
        error = next((e for e in comm.allgather(error) if e), None)
        if error:
            raise SceneError(error)
        same = bool(np.array_equal(ids, np.asarray(sim.layout.owned_ids)))
        if comm.allreduce(int(not same)) > 0:
            raise SceneError(f"--restart {str(self.out_dir)!r}: the checkpoint's rows hold other particles "
                             "than this run's (another partition or version of the set-up)")
        self._local = u
        snap = self.meta["stepper"]
        if (snap.get("ts_type") == sim.stepper.ts_type and snap.get("dt") != sim.dt
                and abs(snap["dt"] - sim.dt) <= 1e-9 * abs(snap["dt"])):
            # run.dt = "auto" from a stability bound that came out a few ulp apart: keep the run's step
            sim.stepper.dt = sim.dt = snap["dt"]
        missing = restore_observers(observers, mine)
        st = self.meta["stepper"]
        say(f"[sphpetsc] restart from {self.folder}: step {st['step']}, t = {st['t']:.6g} s "
            f"(tau {self.meta.get('tau', float('nan')):.4g}), written {self.meta.get('written')} "
            f"({self.meta.get('reason')})")
        for phrase in self.differences(sim):
            say(f"[sphpetsc] restart: {phrase}: not a bitwise continuation")
        if missing:
            say(f"[sphpetsc] restart: the checkpoint's {', '.join(sorted(set(missing)))} not in this run: "
                "their earlier outputs are not continued")

    def apply(self, sim, T) -> int:
        """Put the state into T and the stepper's bookkeeping back (the march calls this); returns the
        index of the first output time not yet observed."""
        T.setArray(self._local)
        snap = self.meta["stepper"]
        same = snap.get("ts_type") == sim.stepper.ts_type and snap.get("dt") == sim.dt
        sim.stepper.resume(T, snap, same_steps=same)
        return int(self.meta["next_output"])

    def note(self):
        """An observer that puts the restart into summary.json ("restarted")."""
        return RestartNote(list(self.meta.get("restarts", [])) + [self.summary()])


class RestartNote:
    """summary.json "restarted": the checkpoint(s) this run was continued from (an observer that
    observes nothing and holds no state: made after the checkpoints' baseline)."""

    state_attrs = ()

    def __init__(self, restarts):
        self.restarts = restarts

    def on_output(self, out):
        return None

    def summary(self):
        return {"restarted": self.restarts}

    def finish(self, out_dir):
        return []
