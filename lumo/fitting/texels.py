"""Texture maps as fitted parameters: a bitmap texture's texels (`mat.kd.data`).

A fit file names a bitmap's texels by their `mi.traverse` key; they fit with the
scalar parameters of the same fit (a `kd` and a `ks` map with one `n`).

The residuals' Jacobian in the texels is sparse and built exactly, per camera sample,
from what Dr.Jit gives at the traced first hits (`lumo_whitted`, traced once):

- the lookup's footprint: which texels each sample reads and with what weights, by
  forward mode through the texture's own `eval`, so that its filter, wrap mode and
  `to_uv` hold as Mitsuba applies them. The texels are coloured so that no lookup reads
  two of one colour (`_colours`), and per colour three tangents give the weight
  (1 on the colour's texels), and with it the row and column (`row + 1`, `col + 1`);
- the radiance's derivative in the looked-up value, `dL/dp_k` per channel `k`, by
  forward mode with a tangent of 1 on every texel of that channel: a lookup's weights
  sum to 1, so it is the derivative in the value read.

With a box filter a pixel is the mean of its samples, so
`J[(pixel, c), (texel, k)] = sqrt(w) / count(pixel) * sum over the pixel's samples of
weight_c * b(sample, texel) * dL_c/dp_k`: a `scipy.sparse` matrix, each sample's
entries summed. The global parameters' columns come from the same pass (a tangent
each), summed per pixel. `lumo.fitting.sparse` solves with it.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib

import drjit as dr
import mitsuba as mi
import numpy as np
import scipy.sparse as sp

from lumo.errors import SceneError, SpecError
from lumo.fitting.sparse import Groups, Linearised
from lumo.fitting.spec import ParameterSpec
from lumo.io import read_exr
from lumo.render.arrays import isolated

# The forward traversals of one pass keep the graph's edges for the next tangent.
_KEEP = dr.ADFlag.ClearInterior | dr.ADFlag.ClearInput | dr.ADFlag.AllowNoGrad


@dataclasses.dataclass(frozen=True)
class TexelMap:
    """A fitted parameter that is a bitmap's texels: its shape `(height, width,
    channels)` and where its texels start in the fit's vector (row-major, channels
    last)."""

    parameter: ParameterSpec
    shape: tuple[int, int, int]
    offset: int

    @property
    def name(self) -> str:
        return self.parameter.name

    @property
    def key(self) -> str:
        return self.parameter.key

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    @property
    def span(self) -> slice:
        return slice(self.offset, self.offset + self.size)


def texel_shape(params: mi.SceneParameters, key: str) -> tuple[int, int, int] | None:
    """The shape of `key`'s texels where it is a bitmap texture's `data`, else None."""
    if key not in params.keys():
        return None
    node, value = params.properties[key][2], params[key]
    if isinstance(node, mi.Texture) and isinstance(value, mi.TensorXf) and value.ndim == 3:
        height, width, channels = (int(s) for s in value.shape)
        return height, width, channels
    return None


def read_texels(value, shape, bounds, *, file, field: str) -> np.ndarray:
    """A map's texels from a fit file's `init` or `truth`: a number (every texel), an
    RGB triple (every texel of a 3-channel map) or an EXR image of the map's size and
    channels (`pathlib.Path`), checked against the bounds.

    Raises:
        SpecError, ImageError: naming the file and the field.
    """
    h, w, c = shape
    if isinstance(value, pathlib.Path):
        texels = read_exr(value, shape=shape, field=field).astype(np.float64)
    else:
        channels = np.atleast_1d(np.asarray(value, dtype=np.float64))
        if len(channels) not in (1, c):
            raise SpecError(f"the map has {c} channel(s), {field.rsplit('.', 1)[-1]} has "
                            f"{len(channels)}", file=file, field=field)
        texels = np.broadcast_to(channels, (h, w, c)).copy()
    lo, hi = bounds
    low, high = float(texels.min()), float(texels.max())
    if low < lo or high > hi:
        raise SpecError(f"texels from {low:g} to {high:g} leave the bounds [{lo:g}, {hi:g}]",
                        file=file, field=field)
    return texels


def _colours(n: int) -> np.ndarray:
    """A colour per index of an axis of `n` texels such that neighbours (with the
    axis wrapped around) differ: the two texels a linear lookup reads along it."""
    colours = np.arange(n) % 2
    if n % 2 and n > 1:
        colours[-1] = 2
    return colours


@dataclasses.dataclass(frozen=True)
class Footprint:
    """Per camera sample, the texels its lookup reads (flat indices `row * width +
    col`, one per colour) and their weights (0 where it reads none of that colour)."""

    texels: np.ndarray  # (samples, colours) int64
    weights: np.ndarray  # (samples, colours) float64


def footprint(texture: mi.Texture, si: mi.SurfaceInteraction3f,
              shape: tuple[int, int, int]) -> Footprint:
    """The texels `texture.eval(si)` reads and their weights, by forward mode through
    the lookup (the module's docstring)."""
    h, w, c = shape
    params = mi.traverse(texture)
    data = params["data"]
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    colour = _colours(h)[rows] * 3 + _colours(w)[cols]
    probe = mi.TensorXf(dr.detach(data))
    dr.enable_grad(probe)
    params["data"] = probe
    params.update()
    texels, weights = [], []
    try:
        with dr.resume_grad():
            value = texture.eval_1(si) if c == 1 else texture.eval(si)[0]
            outputs = []
            for k in np.unique(colour):
                on = (colour == k).astype(np.float32)
                for tangent in (on, on * (rows + 1), on * (cols + 1)):
                    seed = np.zeros(shape, dtype=np.float32)
                    seed[..., 0] = tangent
                    dr.set_grad(probe, mi.TensorXf(seed))
                    dr.forward_to(value, flags=_KEEP)
                    outputs.append(dr.grad(value))
                    dr.clear_grad(value)
            dr.eval(outputs)
        arrays = np.asarray([np.asarray(o, dtype=np.float64) for o in outputs])
    finally:
        params["data"] = dr.detach(data)
        params.update()
    for b, row, col in arrays.reshape(-1, 3, arrays.shape[-1]):
        read = b > 0
        safe = np.where(read, b, 1.0)
        r = np.clip(np.rint(row / safe) - 1, 0, h - 1).astype(np.int64)
        q = np.clip(np.rint(col / safe) - 1, 0, w - 1).astype(np.int64)
        texels.append(np.where(read, r * w + q, 0))
        weights.append(np.where(read, b, 0.0))
    return Footprint(np.stack(texels, axis=1), np.stack(weights, axis=1))


def texture_of(params: mi.SceneParameters, key: str) -> mi.Texture:
    """The texture object whose texels `key` names."""
    return params.properties[key][2]


class TexelJacobian:
    """The sparse Jacobian of a fit's residuals in its maps' texels (and dense in its
    global parameters) for scenes traced once: `linearise` shades every target's
    trace with a tangent per map channel and per global component.

    Arguments:
        renderer: the fit's `Renderer` (its keys the global parameters).
        maps: the fitted maps; masks `(targets, h, w, 3)`, sqrt_w per target: the
            fit's residuals (`lumo.fitting.problem.Problem`).
    """

    def __init__(self, renderer, maps: list[TexelMap], masks: np.ndarray, sqrt_w: np.ndarray):
        self.renderer, self.maps = renderer, maps
        self.masks, self.sqrt_w = masks, sqrt_w
        self.size = sum(m.size for m in maps)
        # The residual row of each (target, pixel, channel); -1 where masked out.
        rows = np.full(masks.shape, -1, dtype=np.int64)
        rows[masks] = np.arange(int(masks.sum()))
        self.rows = rows.reshape(masks.shape[0], -1, masks.shape[-1])
        self._footprints: dict[tuple[int, int], Footprint] = {}
        self._samples: dict[int, tuple] = {}
        self._one_by_one: set[int] = set()  # scenes whose tangents take a pass each

    def _footprint(self, i: int, m: int) -> Footprint:
        if (i, m) not in self._footprints:
            traced = self.renderer.traces.of(i)
            texture = texture_of(self.renderer.values.params[i], self.maps[m].key)
            self._footprints[i, m] = footprint(texture, traced.si, self.maps[m].shape)
        return self._footprints[i, m]

    def _pixels(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Scene `i`'s camera samples, as the trace fixes them: each one's pixel (a box
        filter puts it in the pixel it lies in), `sqrt(w)` over its pixel's sample
        count, and the sensor's weight per channel `(3, samples)`."""
        if i not in self._samples:
            traced = self.renderer.traces.of(i)
            width = self.renderer.scenes[i].sensors()[0].film().crop_size()[0]
            pos = np.asarray(traced.pos).astype(np.int64)
            pixel = pos[1] * width + pos[0]
            count = np.bincount(pixel, minlength=self.rows.shape[1]).astype(np.float64)
            self._samples[i] = (pixel, self.sqrt_w[i] / np.maximum(count[pixel], 1.0),
                                np.asarray(traced.weight, dtype=np.float64).reshape(3, -1))
        return self._samples[i]

    def linearise(self, residuals: np.ndarray, x_globals: np.ndarray) -> Linearised:
        """The Jacobian at the values the scenes hold (the texels written, the globals
        `x_globals`), with the `residuals` there."""
        renderer = self.renderer
        m_rows = int(self.masks.sum())
        texel_parts, global_columns = [], np.zeros((m_rows, renderer.size))
        for i, scene in enumerate(renderer.scenes):
            pixel, scale, weight = self._pixels(i)
            grads = self._sample_tangents(i, scene, renderer.traces.of(i),
                                          renderer.values.params[i], x_globals)
            j = 0
            for m, texel_map in enumerate(self.maps):
                fp = self._footprint(i, m)
                for k in range(texel_map.shape[2]):
                    texel_parts.append(self._entries(i, pixel, scale, weight, grads[j], fp,
                                                     texel_map, k))
                    j += 1
            for k in range(renderer.size):
                global_columns[:, k] += self._pixel_sums(i, pixel, scale, weight, grads[j])
                j += 1
        rows, cols, values = (np.concatenate(parts) for parts in zip(*texel_parts, strict=True))
        texels = sp.csr_matrix((values, (rows, cols)), shape=(m_rows, self.size))
        texels.sum_duplicates()
        return Linearised(residuals, texels, global_columns)

    def _sample_tangents(self, i, scene, traced, params, x_globals) -> list[np.ndarray]:
        """`dL/dp` per camera sample `(3, samples)` for each map channel, then each
        global component, from one shading pass of scene `i`'s trace; where shading
        calls its BSDFs through pointers and Dr.Jit isolates those calls from the edges
        a traversal after the pass would cross, one pass per tangent, its seed set
        before the pass."""
        renderer = self.renderer
        values = [dr.opaque(mi.Float, float(v)) for v in x_globals]
        seeds = [(m, k) for m, texel_map in enumerate(self.maps)
                 for k in range(texel_map.shape[2])]
        def plain():  # the texels and the globals without gradients
            for texel_map in self.maps:
                params[texel_map.key] = dr.detach(params[texel_map.key])
            params.update()
            renderer.values.assign(values, only=i)

        try:
            if i not in self._one_by_one:
                try:
                    return self._tangents_in_one_pass(i, scene, traced, params, values, seeds)
                except RuntimeError as exc:
                    if not isolated(exc):
                        raise
                    self._one_by_one.add(i)
                    plain()
            return self._tangents_one_by_one(i, scene, traced, params, values, seeds)
        finally:
            plain()

    def _seeded(self, params, m: int, k: int | None):
        """Map `m`'s texels in `params` as a fresh leaf with gradients, its tangent that
        of channel `k` (`_channel`; None: no tangent yet)."""
        tensor = mi.TensorXf(dr.detach(params[self.maps[m].key]))
        dr.enable_grad(tensor)
        if k is not None:
            dr.set_grad(tensor, self._channel(m, k))
        params[self.maps[m].key] = tensor
        return tensor

    def _channel(self, m: int, k: int) -> mi.TensorXf:
        """The tangent of map `m`'s channel `k`: 1 at every texel's channel `k`."""
        seed = np.zeros(self.maps[m].shape, dtype=np.float32)
        seed[..., k] = 1.0
        return mi.TensorXf(seed)

    def _tangents_in_one_pass(self, i, scene, traced, params, values, seeds):
        """`_sample_tangents` from one shading pass, forward mode once per tangent over
        its kept graph."""
        tensors = [self._seeded(params, m, None) for m in range(len(self.maps))]
        params.update()
        with dr.resume_grad():
            leaves = self.renderer.values.attach(values, i)
            L = scene.integrator().shade(scene, traced)
            grads = []
            for m, k in seeds:
                dr.set_grad(tensors[m], self._channel(m, k))
                dr.forward_to(L, flags=_KEEP)
                grads.append(dr.grad(L))
                dr.clear_grad(L)
                dr.clear_grad(tensors[m])
            for leaf in leaves:
                dr.set_grad(leaf, 1.0)
                dr.forward_to(L, flags=_KEEP)
                grads.append(dr.grad(L))
                dr.clear_grad(L)
                dr.clear_grad(leaf)
            dr.eval(grads)
        return [np.asarray(g, dtype=np.float64).reshape(3, -1) for g in grads]

    def _tangents_one_by_one(self, i, scene, traced, params, values, seeds):
        """`_sample_tangents` from one shading pass per tangent, each seeded before the
        pass (a map channel's on its texels, a global component's through
        `SceneValues.assign_tangent`)."""
        renderer, grads = self.renderer, []
        for m, k in seeds:
            renderer.values.assign(values, only=i)
            with dr.resume_grad():
                tensor = self._seeded(params, m, k)
                params.update()
                # What the update derived from the texels inside the texture takes its
                # tangent now: the pass's BSDF calls are isolated from the edges to it.
                dr.enqueue(dr.ADMode.Forward, tensor)
                dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
                L = scene.integrator().shade(scene, traced)
                dr.forward_to(L)
                grads.append(np.asarray(dr.grad(L), dtype=np.float64).reshape(3, -1))
            params[self.maps[m].key] = dr.detach(params[self.maps[m].key])
            params.update()
        for k in renderer.values.local[i]:
            renderer.values.assign_tangent(values, i, k)
            with dr.resume_grad():
                L = scene.integrator().shade(scene, traced)
                dr.forward_to(L)
                grads.append(np.asarray(dr.grad(L), dtype=np.float64).reshape(3, -1))
        return grads

    def _entries(self, i, pixel, scale, weight, grad, fp: Footprint, texel_map: TexelMap,
                 k: int):
        """The (row, column, value) entries of map channel `k`'s columns from scene
        `i`'s samples: one per sample, colour channel and texel read."""
        c = texel_map.shape[2]
        rows, cols, values = [], [], []
        for channel in range(3):
            row = self.rows[i, pixel, channel]
            d = scale * weight[channel] * grad[channel]
            for colour in range(fp.weights.shape[1]):
                value = d * fp.weights[:, colour]
                keep = (row >= 0) & (value != 0)
                rows.append(row[keep])
                cols.append(texel_map.offset + fp.texels[keep, colour] * c + k)
                values.append(value[keep])
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(values)

    def _pixel_sums(self, i, pixel, scale, weight, grad) -> np.ndarray:
        """A global component's column: its samples' tangents summed per residual."""
        size = int(self.masks.sum())
        column = np.zeros(size)
        for channel in range(3):
            row = self.rows[i, pixel, channel]
            keep = row >= 0
            column += np.bincount(row[keep], minlength=size,
                                  weights=(scale * weight[channel] * grad[channel])[keep])
        return column


def groups(maps: list[TexelMap]) -> Groups:
    """One normal-matrix block per texel position of maps of one size: its channels in
    every such map (a `kd` and a `ks` map trade off at the same texel)."""
    by_size: dict[tuple[int, int], list[TexelMap]] = {}
    for m in maps:
        by_size.setdefault(m.shape[:2], []).append(m)
    blocks = []
    for (h, w), same in by_size.items():
        texel = np.arange(h * w)[:, None]
        blocks.append(np.concatenate([m.offset + texel * m.shape[2] + np.arange(m.shape[2])
                                      for m in same], axis=1))
    return Groups(tuple(blocks))


def check_traceable(renderer, keys, *, file) -> None:
    """Refuse scenes whose residuals' texel Jacobian `TexelJacobian` cannot build:
    each must trace once (`lumo_whitted`, every fitted key a BSDF's), its pixels depend
    on their first hits alone, and its film must be a box-filtered RGB one.

    Raises:
        SceneError: naming what the scene has, and `method = "adam"`, which fits any.
    """
    from lumo.plugins.scene import local_only
    from lumo.render.analysis import pixel_means, trace_once

    for scene, params in zip(renderer.scenes, renderer.values.params, strict=True):
        why = trace_once(scene, keys, params) or pixel_means(scene)
        if why is None and not local_only(scene):
            why = "its pixels see mirror or refracted rays, whose texture reads move"
        if why is None and renderer.reseed:
            why = "[render] reseed draws new samples at every step"
        if why is not None:
            raise SceneError(f"lumo's texel solver needs a scene traced once: {why}; "
                             f'method = "adam" fits texels in any scene', file=file)


def observed_rms_error(values: np.ndarray, truth: np.ndarray, observed: np.ndarray) -> float:
    """The RMS over the observed texels of `values - truth`, over the RMS of `truth`
    there."""
    if not observed.any():
        return float("nan")
    d, t = values[observed] - truth[observed], truth[observed]
    return float(np.sqrt(np.mean(d * d)) / max(np.sqrt(np.mean(t * t)), 1e-30))
