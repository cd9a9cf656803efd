"""Render frames of a traverse to JPEG files, in this process or in worker processes.

Every image depends only on the world, the traverse, the frame index and the camera, never on
what was rendered before it or on which process rendered it, so the frames of a traverse can
be shared out: ``workers`` processes each hold one renderer (one OpenGL context) and render
blocks of consecutive frames. On Mesa's llvmpipe one single-threaded renderer per core beats
one renderer with a thread per core (the vertex stage, Python and the JPEG encoder run on one
thread; with a process per core they overlap the other process's rasterization), and the
bytes are the same either way. Workers are spawned, not forked, so a parent that holds an
OpenGL context of its own (a notebook, a test) is never copied into them; a script that
starts them needs the ``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import io
import logging
import os
import signal
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PlacecamError
from ..utils.executor import chunks
from ..utils.fileio import atomic_write
from ..utils.parallel import die_with_parent
from .conditions import (
    CAMERA_GAIN_SIGMA,
    CONDITIONS,
    JPEG_QUALITY,
    SWAY_PHASE_PER_FRAME,
    exposure_series,
)
from .mesh import MeshBuilder
from .rig import CAMERA_NAMES, Rig
from .scene import CHUNK_M, MARGIN_BEFORE, World, vehicle
from .traverses import TRAVERSE_INDEX, TraversePlan, rig_pose_at, vehicles_at

log = logging.getLogger(__name__)

FRAMES_PER_TASK = 8  # consecutive frames per task: a worker's parked-car cache stays warm
JPEG_QUEUE = 4  # rendered images that may wait for the JPEG thread (~1 MB each at 640x480)


def image_name(camera: str, i: int) -> str:
    """The image file of camera ``camera`` at frame ``i``, relative to records_data."""
    return f"{camera}/{i:06d}.jpg"


@dataclass
class RenderSetup:
    """What every renderer needs, sent once to each worker."""

    world: World
    rig: Rig
    plans: dict[str, TraversePlan]
    epochs: dict[str, str]  # traverse -> which version of the world it sees
    seed: int
    width: int
    height: int
    # the route chunks to build (a scenario of stretches: those its frames draw); None: all
    chunks: frozenset[int] | None = None


def drawn_route_chunks(plans: dict[str, TraversePlan], frames: dict[str, np.ndarray]
                       ) -> frozenset[int]:
    """Every route chunk a camera draws at the frames ``frames`` (traverse -> indices) of
    ``plans``: the world's mesh needs no other (:func:`render.drawn_chunks`)."""
    from .render import drawn_chunks

    out: set[int] = set()
    for name, idx in frames.items():
        for s in np.asarray(plans[name].s)[np.asarray(idx, dtype=np.int64)]:
            k0, k1 = drawn_chunks(float(s), CHUNK_M, -MARGIN_BEFORE)
            out.update(range(k0, k1 + 1))
    return frozenset(out)


class FrameRenderer:
    """One renderer (one OpenGL context) and the world version it has loaded."""

    def __init__(self, setup: RenderSetup):
        from .render import Renderer
        from .textures import make_textures

        self.setup = setup
        self.renderer = Renderer(setup.width, setup.height, make_textures(setup.seed))
        self.epoch: str | None = None
        self.parked: dict = {}
        self.sensor: dict[str, tuple[np.ndarray, dict[str, float]]] = {}
        self.jpeg: ThreadPoolExecutor | None = None

    def _use_epoch(self, epoch: str) -> None:
        if epoch != self.epoch:
            opaque, alpha = self.setup.world.mesh(epoch, self.setup.chunks)
            self.renderer.set_scene(opaque, alpha, CHUNK_M, -MARGIN_BEFORE)
            self.epoch = epoch

    def _sensor(self, name: str) -> tuple[np.ndarray, dict[str, float]]:
        """Per-frame exposure gain and per-camera gain of traverse ``name`` (seeded)."""
        if name not in self.sensor:
            rng = np.random.default_rng([self.setup.seed, 20, TRAVERSE_INDEX[name]])
            gain = exposure_series(rng, len(self.setup.plans[name].s))
            cam = {c: float(np.exp(rng.normal(0, CAMERA_GAIN_SIGMA))) for c in CAMERA_NAMES}
            self.sensor[name] = (gain, cam)
        return self.sensor[name]

    def frame_images(self, name: str, i: int):
        """The four images of frame ``i`` of traverse ``name``: (camera, H x W x 3 uint8)."""
        st = self.setup
        plan, cond = st.plans[name], CONDITIONS[name]
        self._use_epoch(st.epochs[name])
        gain, cam_gain = self._sensor(name)
        if st.chunks is not None:
            from .render import drawn_chunks

            k0, k1 = drawn_chunks(float(plan.s[i]), CHUNK_M, -MARGIN_BEFORE)
            if not st.chunks.issuperset(range(k0, k1 + 1)):
                raise PlacecamError(f"frame {i} of {name} draws route chunks the world's mesh "
                                    "was not built for")
        self.renderer.set_dynamic(_traffic_vertices(st.world, plan, i, self.parked))
        for k, c in enumerate(CAMERA_NAMES):
            dt = st.rig.offset_us(c)  # an unsynchronized camera: the rig and traffic at t + dt
            if dt:
                self.renderer.set_dynamic(_traffic_vertices(st.world, plan, i, self.parked, dt))
            P = st.rig.true_cam_from_rig[c] * rig_pose_at(plan, i, dt)
            cc = dict(
                cond,
                exposure=cond["exposure"] * gain[i] * cam_gain[c],
                sway_phase=cond.get("sway_phase", 0.0) + SWAY_PHASE_PER_FRAME * i,
            )
            img_seed = (
                st.seed * 1_000_003 + TRAVERSE_INDEX[name] * 100_019 + i * 7 + k
            ) & 0xFFFFFFFF
            blur = -P.R @ (plan.velocity[i] * cond["exposure_s"])
            img = self.renderer.render(
                P.R, P.tvec, st.rig.cameras[c].params, float(plan.s[i]), cc, blur, img_seed
            )
            yield c, img

    def render_frames(self, name: str, frames: list[int], root: Path) -> int:
        """Render and write the four images of each frame in ``frames``; returns the count.

        The JPEG encoding and writing run on a thread of their own (the encoder releases the
        GIL), overlapping the next image's rendering; at most ``JPEG_QUEUE`` images wait.
        """
        if self.jpeg is None:
            self.jpeg = ThreadPoolExecutor(1, thread_name_prefix="placecam-jpeg")
        pending: deque = deque()
        try:
            for i in frames:
                for c, img in self.frame_images(name, i):
                    pending.append(self.jpeg.submit(save_jpeg, img, root / image_name(c, i)))
                    if len(pending) > JPEG_QUEUE:
                        pending.popleft().result()  # re-raises a failed write
        finally:
            while pending:  # every image of the block written (or its error raised)
                pending.popleft().result()
        return len(frames)

    def release(self) -> None:
        if self.jpeg is not None:
            self.jpeg.shutdown(wait=True)
            self.jpeg = None
        self.renderer.release()


def kapture_frames(plan: TraversePlan, rig: Rig, i: int) -> list:
    """The kapture frames of planned frame ``i``: one at its timestamp with every camera's
    image (synchronized), or, with capture offsets, one per camera at its own capture time
    with the rig's written pose then (the GNSS fix only at the trigger's timestamp)."""
    from ..data.dataset import Frame

    g = plan.gnss[i]
    fix = None if not np.isfinite(g).all() else g.copy()
    ts = int(plan.timestamps[i])
    if not rig.capture_offset_us:
        return [Frame(timestamp=ts, images={c: image_name(c, i) for c in CAMERA_NAMES},
                      rig_from_world=plan.written_rig_from_world[i], gnss=fix)]
    return [Frame(timestamp=ts + rig.offset_us(c), images={c: image_name(c, i)},
                  rig_from_world=rig_pose_at(plan, i, rig.offset_us(c), written=True),
                  gnss=fix if rig.offset_us(c) == 0 else None) for c in CAMERA_NAMES]


def default_workers() -> int:
    """One renderer per core this process may use, at most 8 (each holds ~0.5 GB)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(8, cores))


def load_before_egl() -> None:
    """Load torchvision's extension now if it is installed (placecam[learned]): loaded after
    an EGL context of Mesa's llvmpipe exists in the process, it crashes the interpreter
    (a segmentation fault in its module initializer), so a process that renders in-process
    and then extracts learned features loads it first (about 2 s, once)."""
    import importlib.util
    import sys

    if "torchvision" not in sys.modules and importlib.util.find_spec("torchvision") is not None:
        try:
            import torchvision.ops  # noqa: F401  (its C extension, before the EGL context)
        except Exception:  # noqa: BLE001  a broken install loads no extension later either
            pass


class FramePool:
    """Renders blocks of frames with ``workers`` renderers; ``workers`` = 1 stays in-process.

    Worker processes are spawned (a fresh interpreter each): a script that calls
    :func:`placecam.synth.generate` at its top level needs the usual
    ``if __name__ == "__main__":`` guard. A worker that dies (a crash in the OpenGL driver,
    the out-of-memory killer) is replaced and its unfinished blocks are rendered again, at
    most ``RETRIES`` times; the images are the same bytes either way.
    """

    RETRIES = 2

    def __init__(self, setup: RenderSetup, workers: int, executor: str | None = None,
                 scheduler: str | None = None):
        from ..utils.executor import executor_spec

        self.setup = setup
        self.workers = max(1, int(workers))
        self.spec = executor_spec(executor, scheduler, self.workers)
        self.local: FrameRenderer | None = None
        self.pool = None
        if self.spec.kind == "dask":
            pass  # a cluster per render() call: Dask replaces a worker that dies
        elif self.workers == 1:
            load_before_egl()
            self.local = FrameRenderer(setup)
        else:
            self._start()

    def _start(self) -> None:
        from ..utils.parallel import process_pool

        # the cores shared out: one rasterizer thread per worker when workers = cores
        threads = max(1, default_workers() // self.workers)
        self.pool = process_pool(
            self.workers,
            _init_worker,
            (self.setup,),
            context="spawn",
            env={"LP_NUM_THREADS": str(threads)},
        )

    def render(self, name: str, todo: list[int], root: Path, on_done=None) -> None:
        """Render frames ``todo`` of traverse ``name`` into ``root``; ``on_done(n)`` per block."""
        for c in CAMERA_NAMES:
            (root / c).mkdir(parents=True, exist_ok=True)
        blocks = chunks(todo, FRAMES_PER_TASK)
        if self.spec.kind == "dask":
            self._run_dask(name, blocks, root, on_done)
            return
        if self.local is not None:
            for b in blocks:
                n = self.local.render_frames(name, b, root)
                if on_done is not None:
                    on_done(n)
            return
        for attempt in range(self.RETRIES + 1):
            try:
                self._run(name, blocks, root, on_done)
                return
            except BrokenProcessPool as exc:
                self.close()
                if attempt == self.RETRIES:
                    raise PlacecamError(
                        f"renderer processes died {attempt + 1} times while rendering {name} "
                        f"({exc}). If generate() is called from a script, put the call under "
                        "`if __name__ == '__main__':`; workers=1 renders in this process."
                    ) from exc
                log.warning("a renderer process died (%s); starting new ones", exc)
                blocks = [b for b in blocks if not all(frame_rendered(root, i) for i in b)]
                self._start()

    def _run(self, name, blocks, root, on_done) -> None:
        # a few blocks queued per worker: enough to keep them busy, few enough that an error
        # (or Ctrl-C) stops the run soon
        queue = iter(blocks)
        running = set()
        for b in queue:
            running.add(self.pool.submit(_render_in_worker, name, b, root))
            if len(running) >= 3 * self.workers:
                break
        while running:
            done, running = wait(running, return_when=FIRST_COMPLETED)
            for f in done:
                n = f.result()  # re-raises a worker's error here
                if on_done is not None:
                    on_done(n)
                nxt = next(queue, None)
                if nxt is not None:
                    running.add(self.pool.submit(_render_in_worker, name, nxt, root))

    def _run_dask(self, name, blocks, root, on_done) -> None:
        """The blocks as Dask tasks, each worker holding one renderer (a worker plugin)."""
        from ..utils.executor import Task, WorkerSetup, open_executor

        setup = WorkerSetup("render", FrameRenderer, (self.setup,), close="release")
        threads = max(1, default_workers() // self.workers)
        tasks = [Task(name=f"{name} frames {b[0]}-{b[-1]}", fn=_render_block,
                      args=(name, b, root), path=str(root)) for b in blocks]
        with open_executor(self.spec, setup, env={"LP_NUM_THREADS": str(threads)}) as ex:
            for _, n in ex.completed(tasks):
                if on_done is not None:
                    on_done(n)

    def close(self) -> None:
        if self.local is not None:
            self.local.release()
            self.local = None
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None


def frame_rendered(root: Path, i: int) -> bool:
    """Whether all four images of frame ``i`` are in ``root`` (records_data)."""
    return all((root / image_name(c, i)).exists() for c in CAMERA_NAMES)


# the worker process's renderer, or the error that kept it from starting (one per process)
_WORKER: FrameRenderer | None = None
_WORKER_ERROR: BaseException | None = None


def _init_worker(setup: RenderSetup) -> None:
    global _WORKER, _WORKER_ERROR
    die_with_parent(sig=signal.SIGTERM)  # renderers end on SIGTERM, as they always have
    try:
        _WORKER = FrameRenderer(setup)
    except Exception as exc:  # e.g. no EGL: raised again, with its message, by the first task
        _WORKER_ERROR = exc


def _render_block(renderer: FrameRenderer, name: str, frames: list[int], root: Path) -> int:
    """A Dask worker's block of frames, with its renderer."""
    return renderer.render_frames(name, frames, root)


def _render_in_worker(name: str, frames: list[int], root: Path) -> int:
    if _WORKER is None:
        raise _WORKER_ERROR or PlacecamError("render worker was not initialised")
    return _WORKER.render_frames(name, frames, root)


def save_jpeg(img: np.ndarray, path: Path) -> None:
    """Write ``img`` as JPEG atomically (a temporary file, then a rename)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(
        buf, format="JPEG", quality=JPEG_QUALITY, subsampling=0, optimize=False
    )
    atomic_write(path, lambda tmp: tmp.write_bytes(buf.getvalue()))


def _traffic_vertices(world: World, plan: TraversePlan, i: int, cache: dict | None = None,
                      dt_us: int = 0):
    """Vertices of the vehicles around frame ``i`` (``dt_us`` after it); a parked car's are
    built once (``cache``)."""
    items = vehicles_at(plan, i, world, dt_us)
    if not items:
        return None
    parts = []
    for s, d, dh, v in items:
        key = id(v)
        if cache is not None and key in cache:
            parts.append(cache[key])
            continue
        mb = MeshBuilder(1e9, -1e9)
        c, _, n, h = world.route.frame(s)
        vehicle(
            mb,
            0.0,
            c + d * n,
            float(h) + dh,
            v["length_m"],
            v["width_m"],
            v["height_m"],
            "paint",
            tuple(v["tint"]),
        )
        verts = mb.build()[0]
        if cache is not None and v["direction"] == "parked":
            cache[key] = verts
        parts.append(verts)
    return np.concatenate(parts)
