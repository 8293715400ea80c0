"""Parent side of benchmarks.performance.worker: start a worker (under mpiexec for > 1 rank), send commands,
read the answers.  Several workers can be alive at once, so their timings are taken in turns."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

from ..common import MPIEXEC, ROOT


class WorkerError(RuntimeError):
    pass


class Worker:
    def __init__(self, overrides, ranks=1, case="static-cuboid", module="benchmarks.performance.worker",
                 extra=(), timeout=None, python=None):
        cmd = [python or sys.executable, "-m", module, "--case", case]
        for o in overrides:
            cmd += ["--set", o]
        cmd += list(extra)
        if ranks > 1:
            cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
        self.cmd, self.ranks = cmd, ranks
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=env, bufsize=1)
        self._stderr = []
        self._t = threading.Thread(target=self._drain, daemon=True)
        self._t.start()
        self.ready = self._read()

    def _drain(self):
        for line in self.proc.stderr:
            self._stderr.append(line)
            del self._stderr[:-200]

    def _read(self):
        while True:
            line = self.proc.stdout.readline()
            if not line:
                self.proc.wait()
                raise WorkerError(f"worker {' '.join(self.cmd)} ended ({self.proc.returncode}):\n"
                                  + "".join(self._stderr[-40:]))
            if line.startswith("@@ "):
                msg = json.loads(line[3:])
                if not msg.get("ok"):
                    raise WorkerError(f"{msg.get('op')}: {msg.get('error')}\n" + "".join(self._stderr[-20:]))
                return msg

    def __call__(self, op, **kw):
        self.proc.stdin.write(json.dumps({"op": op, **kw}) + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self):
        if self.proc.poll() is None:
            try:
                self("quit")
            except (WorkerError, BrokenPipeError, OSError):
                pass
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
