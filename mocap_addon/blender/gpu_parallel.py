"""Parallel part searches: each criterion pass's tiles shared between this process and worker processes.

A criterion pass renders the searched part for every hypothesis in every tracking view, one tile per
(view, hypothesis), and pools the tiles' sums (thesis eq. 7.6-7.7). The tiles are independent until
that pooling, so a :class:`ParallelPartRenderer` keeps one
:class:`~mocap_addon.blender.gpu_render.GPUPartRenderer` here and one in each worker process (started
with ``multiprocessing``'s *spawn*, each with its own GPU context: on a CPU without a GPU, Mesa's
llvmpipe rasterises on the process's own core). Every call that changes what the criterion sees (the
frame, the textures, the part search's start, ...) goes to all of them. A pass of at least
:attr:`ParallelPartRenderer.min_parallel` hypotheses (a population step, a simplex's start) is
shared: each process draws a contiguous share of the pass's tiles (``GPUPartRenderer.view_sums``'s
``share``) and :meth:`ParallelPartRenderer.evaluate` adds up the shares (each is 0 outside its tiles).
The shares follow the processes' measured times, so a view that costs more (a part seen end-on, more
occluders) does not leave a process idle. Smaller passes are drawn here alone (in the tracker,
sharing single hypotheses too did not pay: bench/RENDERER.md).

Every process lays out a pass over all its tiles whichever it draws, so each tile's pixels are those
of one renderer drawing them all, and so are its sums: bit for bit without the edge term; with it,
also unless a tile's outline smoothing reaches, within a few pixels, a neighbouring tile that another
process draws (tests/blender/test_gpu_parallel.py compares them).

On the 2-core CPU with llvmpipe this nearly halves a batched pass (``bench/renderer.py``, README). The
tracker does not use it by default (``bench/tracker.py --workers``): its passes are mostly one
hypothesis, and with a worker mirroring its part searches on the same two cores it ran slower.

Workers need a Python that can ``import bpy`` (the PyPI ``bpy`` module); inside Blender's own binary
:func:`make_parallel` falls back to one process with a message.
"""
from __future__ import annotations

import multiprocessing
import os
import sys
import traceback
import weakref

import numpy as np

from ..errors import MocapError

START_TIMEOUT_S = 120.0
"""Seconds a worker may take to start (import bpy, initialise its GPU context, build its buffers)."""

SPIN_S = 0.05
"""Seconds a process busy-waits for its partner (a request or an answer) before it blocks: a criterion
evaluation takes ~1-3 ms, and waking a blocked process costs ~0.1-0.3 ms on a small VM."""

MIN_PARALLEL = 2
"""Hypotheses a pass needs to be shared with the workers (smaller passes are drawn in this process)."""

MAX_SHARED_HYPOTHESES = 256
"""Hypotheses per request sent through shared memory (larger requests go through the pipe)."""

MIN_SHARE = 0.05
"""The smallest fraction of a pass's tiles a process is given."""

_FORWARDED = ("set_frame", "set_textures", "set_anchor", "set_edges", "set_region", "set_cross",
              "set_background", "begin_part", "end_part", "free")
"""The renderer calls every process makes (what each process's criterion depends on)."""


def auto_workers() -> int:
    """Processes to share criterion passes: one per CPU core this process may use
    (``os.sched_getaffinity`` where there is one)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, int(cores))


class _Channel:
    """The fast path of one worker's criterion requests: shared memory and two semaphores.

    ``hdr`` int64 [commands sent before the request, K, channels of the answer, status (0 ok, 1 error:
    the message follows on the pipe)]; ``fhdr`` float64 [share start, share end, the worker's seconds
    for its share]; ``poses`` the request's (K, B, 3, 3); ``sums`` the answer's (K, nV, C). ``req`` /
    ``ans`` are posted by the main process / the worker; waiting spins on a non-blocking acquire (an
    atomic, no system call) for :data:`SPIN_S`, then blocks."""

    def __init__(self, ctx, n_bones, n_views):
        from multiprocessing import shared_memory

        self.n_bones, self.n_views = int(n_bones), int(n_views)
        self.shm = shared_memory.SharedMemory(create=True, size=8 * self._size())
        self.req, self.ans = ctx.Semaphore(0), ctx.Semaphore(0)
        self._views()

    def _size(self):
        return 8 + MAX_SHARED_HYPOTHESES * (self.n_bones * 9 + self.n_views * 5)

    def _views(self):
        buf = np.ndarray((self._size(),), np.float64, buffer=self.shm.buf)
        self.hdr = buf[:4].view(np.int64)
        self.fhdr = buf[4:8]
        n_p = MAX_SHARED_HYPOTHESES * self.n_bones * 9
        self.poses = buf[8:8 + n_p]
        self.sums = buf[8 + n_p:]

    def __getstate__(self):
        return {"name": self.shm.name, "n_bones": self.n_bones, "n_views": self.n_views, "req": self.req,
                "ans": self.ans}

    def __setstate__(self, d):
        from multiprocessing import shared_memory

        self.n_bones, self.n_views, self.req, self.ans = d["n_bones"], d["n_views"], d["req"], d["ans"]
        self.shm = shared_memory.SharedMemory(name=d["name"])
        self._views()

    def close(self, unlink=False):
        self.hdr = self.fhdr = self.poses = self.sums = None
        try:
            self.shm.close()
            if unlink:
                self.shm.unlink()
        except (OSError, BufferError):
            pass


def _wait(sem, alive=None):
    """Acquire ``sem``: spin :data:`SPIN_S`, then block in short waits; False when ``alive()`` turns
    False (the partner process ended) first."""
    import time

    t_end = time.perf_counter() + SPIN_S
    while not sem.acquire(False):
        if time.perf_counter() > t_end:
            while not sem.acquire(True, 0.1):
                if alive is not None and not alive():
                    return False
            return True
    return True


def _serve(conn, chan):
    """A worker's loop: build its renderer (from the first message: rig, cameras, options), then run the forwarded calls (pipe) and answer criterion
    requests (the shared-memory channel ``chan``, or ``sums`` on the pipe) with the sums of its share of
    the tiles. The first error is kept and returned to every later request (the worker's state may no
    longer match the main process's)."""
    import time

    try:
        _, rig, cameras, kwargs = conn.recv()

        import bpy  # noqa: F401 - the gpu module comes with it

        from .gpu_render import GPUPartRenderer

        r = GPUPartRenderer(rig, cameras, **kwargs)
        conn.send(("ready", r.renderer_name))
    except BaseException as e:   # noqa: BLE001 - reported to the main process
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    error = None
    done = 0   # pipe commands run

    def sums(poses, share):
        nonlocal error
        if error is None:
            try:
                return r.view_sums(poses, share)
            except Exception as e:   # noqa: BLE001
                error = f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}"
        return None

    def command():   # one pipe message; False on close or when the main process is gone
        nonlocal error, done
        try:
            name, args, kw = conn.recv()
        except (EOFError, OSError):
            return False
        done += 1
        if name == "close":
            return False
        if name == "sums":
            out = sums(*args)
            conn.send(("ok", out) if out is not None else ("error", error))
        elif error is None:
            try:
                getattr(r, name)(*args, **kw)
            except Exception as e:   # noqa: BLE001
                error = f"{name}: {type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}"
        return True

    idle = time.perf_counter()
    while True:
        if chan.req.acquire(False) or (time.perf_counter() - idle > SPIN_S and chan.req.acquire(True, 0.05)):
            while done < chan.hdr[0]:   # the calls sent before this request come first
                if not command():
                    return
            K = int(chan.hdr[1])
            t0 = time.perf_counter()
            out = sums(chan.poses[:K * chan.n_bones * 9].reshape(K, chan.n_bones, 3, 3),
                       (float(chan.fhdr[0]), float(chan.fhdr[1])))
            chan.fhdr[2] = time.perf_counter() - t0
            if out is None:
                chan.hdr[3] = 1
                conn.send(("error", error))
            else:
                chan.hdr[2], chan.hdr[3] = out.shape[2], 0
                chan.sums[:out.size] = out.ravel()
            chan.ans.release()
            idle = time.perf_counter()
        elif conn.poll(0):
            if not command():
                return
            idle = time.perf_counter()


def _child_sys_path():
    """``sys.path`` for a worker: this one without the ``bpy`` module's own script folders (added when
    ``bpy`` is imported; from them ``import bpy`` would find Blender's Python package, not the module)."""
    import importlib.util

    try:
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.origin:
        return list(sys.path)
    pkg = os.path.dirname(os.path.abspath(spec.origin)) + os.sep
    return [p for p in sys.path if not os.path.abspath(p).startswith(pkg)]


def _stop(workers):
    """Close the workers' pipes, end their processes and free their shared memory (finaliser: also on
    exit)."""
    for w in workers:
        try:
            w.conn.send(("close", (), {}))
        except (OSError, EOFError, ValueError):
            pass
    for w in workers:
        w.proc.join(timeout=5)
        if w.proc.is_alive():
            w.proc.terminate()
        try:
            w.conn.close()
        except OSError:
            pass
        w.chan.close(unlink=True)
    workers.clear()


class _Worker:
    """One worker process: its pipe, shared-memory channel and the count of calls sent."""

    def __init__(self, proc, conn, chan, index):
        self.proc, self.conn, self.chan, self.index, self.sent = proc, conn, chan, index, 0


class ParallelPartRenderer:
    """A :class:`~mocap_addon.blender.gpu_render.GPUPartRenderer` whose criterion passes are shared
    between this process and ``workers - 1`` worker processes, tile by tile (module docstring).

    Parameters
    ----------
    rig, cameras : as ``GPUPartRenderer``.
    workers : processes in all (this one included); 1 = no worker.
    **kwargs : ``GPUPartRenderer`` options (the same in every process).

    Raises MocapError when a worker cannot start (with its message). Call :meth:`close` when done (also
    done when the object is collected or the interpreter exits).
    """

    def __init__(self, rig, cameras, workers=2, **kwargs):
        from .gpu_render import GPUPartRenderer

        cameras = list(cameras)
        n = max(1, int(workers))
        self.local = GPUPartRenderer(rig, cameras, **kwargs)
        self.min_parallel = MIN_PARALLEL
        """Hypotheses a pass needs to be shared with the workers (:data:`MIN_PARALLEL`)."""
        self.widths = np.full(n, 1.0 / n)
        """Each process's fraction of a shared pass's tiles (this one's first), following their times."""
        self.passes = 0
        """Shared passes so far."""
        self.failure = ""
        """Why the workers were dropped, when one failed (this process then draws every tile)."""
        self._workers = []
        self._finalizer = weakref.finalize(self, _stop, self._workers)
        ctx = multiprocessing.get_context("spawn")
        try:
            for i in range(1, n):
                mine, theirs = ctx.Pipe()
                chan = _Channel(ctx, rig.n_bones, len(cameras))
                # the process gets only its pipe and channel: multiprocessing writes a new process's
                # arguments before it lets go of the pipe's other end, so a worker that died early would
                # block a large write for ever; the rig and cameras follow on the pipe (_serve)
                proc = ctx.Process(target=_serve, args=(theirs, chan), daemon=True, name=f"mocap-renderer-{i}")
                self._workers.append(_Worker(proc, mine, chan, i))
                saved = list(sys.path)
                sys.path[:] = _child_sys_path()   # spawn hands the worker this process's sys.path
                try:
                    proc.start()
                finally:
                    sys.path[:] = saved
                theirs.close()
                try:
                    mine.send(("init", rig, cameras, kwargs))
                except (OSError, EOFError):
                    pass   # it ended: said below, with its exit code
            for w in self._workers:
                waited = 0.0
                while not w.conn.poll(0.25):
                    waited += 0.25
                    if w.proc.exitcode is not None or waited > START_TIMEOUT_S:
                        raise MocapError(f"renderer worker {w.index} "
                                         + (f"ended (exit code {w.proc.exitcode}) before it started"
                                            if w.proc.exitcode is not None else
                                            f"did not start within {START_TIMEOUT_S:.0f} s"))
                try:
                    kind, msg = w.conn.recv()
                except (EOFError, OSError):   # its end of the pipe closed: it ended
                    w.proc.join(timeout=5)
                    raise MocapError(f"renderer worker {w.index} ended (exit code {w.proc.exitcode}) before it "
                                     "started") from None
                if kind != "ready":
                    raise MocapError(f"renderer worker {w.index} could not start: {msg}")
        except BaseException:
            self.close()
            raise

    @property
    def n_processes(self) -> int:
        return 1 + len(self._workers)

    def close(self) -> None:
        """End the worker processes (the renderer of this process stays usable and draws every tile)."""
        self._finalizer()

    def __getattr__(self, name):
        # everything not forwarded (cameras, faces, rigid, render, depth_maps, occlusion_ratios, ...)
        # is this process's renderer's
        if name in _FORWARDED:
            return lambda *a, **kw: self._forward(name, a, kw)
        return getattr(self.__dict__["local"], name)

    def _send(self, w, msg):
        try:
            w.conn.send(msg)
        except (OSError, EOFError, ValueError) as e:
            raise MocapError(f"renderer worker {w.index} stopped ({e})") from None
        w.sent += 1

    def _forward(self, name, args, kwargs):
        getattr(self.local, name)(*args, **kwargs)
        self._broadcast((name, args, kwargs))

    def _broadcast(self, msg):
        """Send a call to every worker; one that can't take it (it ended) drops the workers (this process
        then draws every tile; :attr:`failure` says why)."""
        try:
            for w in self._workers:
                self._send(w, msg)
        except MocapError as e:
            self.close()
            self.failure = str(e)

    def learn_textures(self, images, pose, frame=0, root_offset=None, tol=0.01):
        """``GPUPartRenderer.learn_textures`` here, the learned set installed in every process."""
        ts = self.local.learn_textures(images, pose, frame=frame, root_offset=root_offset, tol=tol)
        self._broadcast(("set_textures", (ts,), {}))
        return ts

    def _failed(self, w, what):
        return MocapError(f"renderer worker {w.index} {what}")

    def shares(self):
        """The (f0, f1) share of each process (this one's first), from :attr:`widths`."""
        edges = np.concatenate([[0.0], np.cumsum(self.widths)])
        edges[-1] = 1.0
        return [(float(edges[i]), float(edges[i + 1])) for i in range(len(self.widths))]

    def view_sums(self, poses) -> np.ndarray:
        """(K, nV, C) per-view sums (see ``GPUPartRenderer.view_sums``): the processes' shares drawn at
        the same time and added up, or all here when ``K`` < :attr:`min_parallel` (or once a worker has
        failed: :attr:`failure` says why)."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim == 3:
            poses = poses[None]
        K = len(poses)
        if K < self.min_parallel or not self._workers:
            return self.local.view_sums(poses)
        if self.local._part is None:
            raise MocapError("begin_part() must be called before evaluate()")
        try:
            out, times = self._shared_sums(poses)
        except MocapError as e:   # a worker failed: drop the workers, draw here alone from now on
            self.close()
            self.failure = str(e)
            return self.local.view_sums(poses)
        except BaseException:   # interrupted: an answer may be in flight, so the workers can't be paired again
            self.close()
            raise
        self._balance(times)
        return out

    def _shared_sums(self, poses):
        import time

        K = len(poses)
        shares = self.shares()
        shared = K <= MAX_SHARED_HYPOTHESES
        for w in self._workers:
            if shared:
                w.chan.poses[:poses.size] = poses.ravel()
                w.chan.hdr[0], w.chan.hdr[1] = w.sent, K
                w.chan.fhdr[:2] = shares[w.index]
                w.chan.req.release()
            else:
                self._send(w, ("sums", (poses, shares[w.index]), {}))
        t0 = time.perf_counter()
        out = self.local.view_sums(poses, shares[0])
        times = np.zeros(len(self.widths))
        times[0] = time.perf_counter() - t0
        for w in self._workers:
            if shared:
                if not _wait(w.chan.ans, w.proc.is_alive):
                    raise self._failed(w, f"ended (exit code {w.proc.exitcode})")
                if w.chan.hdr[3] != 0:
                    raise self._failed(w, f"failed: {w.conn.recv()[1]}")
                C = int(w.chan.hdr[2])
                out += w.chan.sums[:out.size].reshape(K, out.shape[1], C)   # 0 outside its share
                times[w.index] = float(w.chan.fhdr[2])
            else:
                try:
                    kind, val = w.conn.recv()
                except (OSError, EOFError) as e:
                    raise self._failed(w, f"stopped ({e})") from None
                if kind != "ok":
                    raise self._failed(w, f"failed: {val}")
                out += val
        return out, times

    def _balance(self, times):
        """Move the shares towards equal times: each process's new width in proportion to its measured
        speed (width / time), halfway, at least :data:`MIN_SHARE`."""
        self.passes += 1
        if np.all(times > 0):
            target = self.widths / times
            target /= target.sum()
            w = np.maximum(0.5 * (self.widths + target), MIN_SHARE)
            self.widths = w / w.sum()

    def evaluate(self, poses):
        """Criterion of ``K`` hypotheses, as ``GPUPartRenderer.evaluate`` (the same values)."""
        return self.local.combine_sums(self.view_sums(poses))


def make_parallel(rig, cameras, workers=0, log=None, **kwargs):
    """A :class:`ParallelPartRenderer` over ``workers`` processes (0 = :func:`auto_workers`), or a plain
    ``GPUPartRenderer`` when that is one process or the workers cannot start (``log`` gets the reason,
    e.g. inside Blender's own binary, whose Python has no ``bpy`` module)."""
    from .gpu_render import GPUPartRenderer

    n = auto_workers() if int(workers) <= 0 else int(workers)
    if n > 1:
        try:
            return ParallelPartRenderer(rig, cameras, workers=n, **kwargs)
        except MocapError as e:
            if log is not None:
                log(f"rendering in one process: {e}")
    return GPUPartRenderer(rig, cameras, **kwargs)
