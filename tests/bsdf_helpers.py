"""Helpers the BSDF plugin tests share: random directions, interactions, vectors."""

import drjit as dr
import mitsuba as mi
import numpy as np


def directions(rng, count, upper=False):
    """`count` uniformly distributed unit vectors, shape (3, count) (upper hemisphere
    only if `upper`)."""
    d = rng.normal(size=(3, count))
    d /= np.linalg.norm(d, axis=0)
    if upper:
        d[2] = np.abs(d[2])
    return d


def interaction(wi):
    """A surface interaction whose only content is the local direction `wi`."""
    si = dr.zeros(mi.SurfaceInteraction3f, dr.width(wi))
    si.wi = wi
    return si


def vec(d):
    """A `mi.Vector3f` from an array of shape (3, count)."""
    return mi.Vector3f(d[0], d[1], d[2])
