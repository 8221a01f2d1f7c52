"""The traces of a fit's scenes and their memory: each scene's trace of what no fitted
parameter moves (`lumo.plugins.protocol.TraceOnce`), cached per seed and spp within a
budget of bytes (`Traces`), and the room its frozen passes make for a tree of mirror
and refracted rays traced anew, grown when the tree outgrows it."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import cast

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.plugins.protocol import TraceOnce, sampled_pixels
from lumo.render.analysis import fixed_tree, moved_light, scaled_light
from lumo.render.values import SceneValues

__all__ = ["Traces", "trace_bytes"]


class Traces:
    """The cached traces of a fit's scenes (`lumo.plugins.protocol.TraceOnce`), per
    scene, seed and spp, drawn by `sampler` (None: each scene's own); `seconds` is the
    time spent tracing. `seed` and `spp` are the renderer's own samples (`of`, `kept`).

    `budget`: the bytes the cached traces may hold (None: no bound). The traces of the
    scenes that fit in it are kept; any other is traced each time it is asked for and
    dropped after (the last one asked for is held until the next, so that a render
    that asks several times traces once).
    """

    def __init__(self, scenes: Sequence[mi.Scene], traceable: Sequence[bool], seed: int,
                 spp: int, sampler: mi.Sampler | None = None,
                 trees: Sequence[bool] | None = None, budget: int | None = None,
                 scaled: Sequence[dict] | None = None, moved: Sequence[tuple] | None = None):
        self.scenes = scenes
        self.traceable = traceable
        self.seed, self.spp = seed, spp
        self.sampler = sampler
        # Per scene, whether its tree of mirror and refracted rays is traced once too,
        # and the fitted keys that scale a light, `{key: (index, name)}`
        # (`lumo.render.analysis.scaled_light`), which a trace holds at 1.
        self.trees = [False] * len(scenes) if trees is None else trees
        self.scaled = [{} for _ in scenes] if scaled is None else scaled
        # Per scene, the emitters a fitted key places (`moved_light`), lit anew at each
        # shading.
        self.moved = [() for _ in scenes] if moved is None else moved
        self.budget = budget
        self._cache: dict[tuple[int, int, int], object] = {}
        self._held = 0  # the bytes the cache holds
        self._last: tuple | None = None  # (key, trace) of the last trace not cached
        self._per_sample: float | None = None  # bytes per camera sample, once measured
        self._capacities: dict[int, tuple] = {}  # scene -> its tree's, `capacities`
        self.seconds = 0.0

    @classmethod
    def fitted(cls, scenes: Sequence[mi.Scene], values: SceneValues,
               traceable: Sequence[bool], seed: int, spp: int, sampler: mi.Sampler | None,
               budget: int | None) -> Traces:
        """The traces of `scenes` for a fit of their keys (`values`'): each scene's
        tree traced once where no key of it bends a ray (`fixed_tree`), its lights that
        a key scales held at 1 (`scaled_light`), those a key places lit anew
        (`moved_light`)."""
        keys = [values.scene_keys(i) for i in range(len(scenes))]
        return cls(scenes, traceable, seed, spp, sampler,
                   [t and fixed_tree(s, k, p) for t, s, k, p in
                    zip(traceable, scenes, keys, values.params, strict=True)],
                   budget=budget,
                   scaled=[{key: scaled_light(s, key) for key in k
                            if scaled_light(s, key) is not None}
                           for s, k in zip(scenes, keys, strict=True)],
                   moved=[tuple(sorted({moved_light(s, key) for key in k} - {None}))
                          for s, k in zip(scenes, keys, strict=True)])

    # ------------------------------------------------------------ the cache and its bytes
    def of(self, i: int):
        """Scene `i`'s trace of the renderer's own samples (`seed`, `spp`), traced now
        if not yet."""
        return self.get(i, self.seed, self.spp)

    def kept(self, i: int) -> bool:
        """Whether scene `i`'s trace of the renderer's own samples is kept (traced, within
        the budget; else it is traced again each time it is asked for)."""
        return (i, self.seed, self.spp) in self._cache

    def get(self, i: int, seed: int, spp: int):
        """Scene `i`'s trace for `seed` and `spp`, traced now if not yet: with every
        other traceable scene not traced yet whose trace fits in the budget, evaluated
        together in one kernel."""
        key = (i, seed, spp)
        if key in self._cache:
            return self._cache[key]
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        start = time.perf_counter()
        pending = [i] + [j for j in range(len(self.scenes)) if j != i and self.traceable[j]
                         and (j, seed, spp) not in self._cache]
        if self.budget is not None:  # as many as fit, by the bytes a sample takes
            room: float = self.budget - self._held
            fits = []
            for j in pending:
                size = self._samples(j, spp) * (self._per_sample or _TRACE_BYTES)
                if size <= room:
                    fits.append(j)
                    room -= size
            pending = fits if i in fits else [i]
        held = {j: _at_one(self.scenes[j], self.scaled[j]) for j in pending}
        try:
            scheduled = {j: _integrator(self.scenes[j]).schedule_trace(
                self.scenes[j], self.scenes[j].sensors()[0], seed, spp, self.sampler,
                tree=self.trees[j], scaled=tuple(self.scaled[j].values()),
                moved=self.moved[j]) for j in pending}
            self._last = None  # freed before the new ones are evaluated
            dr.eval()
        finally:
            for j, values in held.items():  # the lights' own values back
                _at_one(self.scenes[j], self.scaled[j], values)
        for j, traced in scheduled.items():
            traced = _integrator(self.scenes[j]).finish_trace(self.scenes[j], traced)
            size = trace_bytes(traced)
            self._per_sample = max(self._per_sample or 0.0,
                                   size / max(dr.width(traced.valid), 1))
            if self.budget is None or self._held + size <= self.budget:
                self._cache[j, seed, spp] = traced
                self._held += size
            elif j == i:
                self._last = (key, traced)
        self.seconds += time.perf_counter() - start
        if key in self._cache:
            return self._cache[key]
        assert self._last is not None  # scene `i`'s trace, where the budget left it out
        return self._last[1]

    def _samples(self, i: int, spp: int) -> int:
        """The camera samples of scene `i`'s trace at `spp` (its film and border)."""
        return sampled_pixels(self.scenes[i].sensors()[0].film()) * spp

    def forget(self, seed: int) -> None:
        """Forget the traces of `seed`."""
        for key in [k for k in self._cache if k[1] == seed]:
            self._held -= trace_bytes(self._cache.pop(key))
        if self._last is not None and self._last[0][1] == seed:
            self._last = None

    def clear(self) -> None:
        """Forget every trace: the next `get` traces again."""
        self._cache.clear()
        self._held, self._last = 0, None

    # ------------------------------------------------------ the room for a tree traced anew
    def capacities(self, i: int) -> tuple[int, ...] | None:
        """The rays per level that scene `i`'s frozen passes make room for in a tree of
        mirror and refracted rays traced anew (`lumo_whitted.shade_within`): the
        widths at the values of the first call, with a quarter more and 64 to spare;
        None without such a tree."""
        if self.of(i).draws is None:
            return None
        if i not in self._capacities:
            scene = self.scenes[i]
            self._capacities[i] = _room(_integrator(scene).tree_widths(scene, self.of(i)))
        return self._capacities[i]

    def overflows(self, i: int, counts) -> bool:
        """Whether a pass of scene `i` had more rays in a level of its tree than
        `capacities(i)` (its `counts`, from `shade_within`): then it must `grow` and run
        again."""
        capacities, counts = self._capacities[i], [int(c) for c in np.asarray(counts)]
        past = counts[len(capacities)] if len(counts) > len(capacities) else 0
        return past > 0 or any(n > c for n, c in zip(counts, capacities, strict=False))

    def grow(self, i: int) -> None:
        """Make room in scene `i`'s capacities for its tree at the values it holds (the
        counts of a level below one that overflowed are short: the widths are traced)."""
        scene, capacities = self.scenes[i], self._capacities[i]
        widths = _integrator(scene).tree_widths(scene, self.of(i))
        room = _room(widths)
        grown = tuple(max(room[k] if k < len(room) else 0,
                          capacities[k] if k < len(capacities) else 0)
                      for k in range(max(len(room), len(capacities))))
        if grown == capacities:
            raise RuntimeError(f"lumo: the ray tree of target {i} outgrew its capacities "
                               f"{capacities}, and its traced widths {widths} do not")
        self._capacities[i] = grown


def _integrator(scene: mi.Scene) -> TraceOnce:
    """The integrator of a traceable scene, which traces once."""
    return cast(TraceOnce, scene.integrator())


def _room(widths) -> tuple[int, ...]:
    """Capacities for a tree's levels of `widths` rays (`Traces.capacities`)."""
    return tuple(int(w) + int(w) // 4 + 64 for w in widths)


def _at_one(scene: mi.Scene, scaled: dict, values: dict | None = None) -> dict:
    """Set the keys `scaled` (`Traces.scaled`) of `scene` to 1 (or to `values`), and
    return what they held."""
    if not scaled:
        return {}
    params = mi.traverse(scene)
    held = {key: type(params[key])(params[key]) for key in scaled}
    for key in scaled:
        params[key] = values[key] if values is not None else type(params[key])(1.0)
    params.update()
    return held


# The bytes a camera sample's trace is taken to hold until one is measured: above what
# lumo's BSDFs keep under a few lights (52 measured under one, 28 more per light).
_TRACE_BYTES = 256


def trace_bytes(traced) -> int:
    """The bytes of the arrays a trace holds (each array once; literals and arrays of
    one entry, which stand for every sample, count nothing)."""
    seen: set[int] = set()

    def size(value) -> int:
        if isinstance(value, list | tuple):
            return sum(size(v) for v in value)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return sum(size(getattr(value, f.name)) for f in dataclasses.fields(value))
        struct = getattr(type(value), "DRJIT_STRUCT", None)
        if struct is not None:
            return sum(size(getattr(value, name)) for name in struct)
        if not dr.is_array_v(value):
            return 0
        if dr.depth_v(value) > 1:
            return sum(size(value[k]) for k in range(len(value)))
        if value.index in seen or dr.width(value) <= 1 or value.state == dr.VarState.Literal:
            return 0
        seen.add(value.index)
        return dr.width(value) * dr.itemsize_v(value)

    return size(tuple(traced))
