"""The clearance a raised LunarLander surface must leave: the ``raise_limit`` helper.

``specs/lunar_lander.relax`` may raise the whole surface by ``delta``. Raising every
point by ``delta`` keeps the surface's shape and leaves gravity, the engines and the
seed's engine dispersion as they were, so from the lander's point of view the raised
state is the original one with the lander ``delta`` lower (same velocity, angle and
spin). What a raise can take away is therefore *room to recover*: a lander falling fast,
or tilted, close to the ground may have been able to stop in the original state and no
longer in the raised one. Terrain the lander cannot reach before it has stopped its
descent does not matter for that: once it hovers upright it can climb (the main engine
out-accelerates gravity) and fly wherever the original could.

The model of a recovery, each phase bounded pessimistically:

1. **Right the lander, if it is tilted too far to brake.** Its *effective tilt* is its
   angle plus the turn its spin adds before a side engine stops it (``ω² / 2α`` when the
   spin turns it further from upright). Beyond ``BRAKE_TILT`` the side engines turn it
   at ``SPIN_ACCEL`` (measured 4.7–5.2 rad/s²; 4 counted): stopping the spin takes
   ``|ω| / α``, turning back to ``BRAKE_TILT`` at most ``2 sqrt(excess / α)``
   (bang-bang). Meanwhile it falls freely: no thrust is counted.
2. **Brake.** Full main thrust at the effective tilt θ decelerates the descent at
   ``ENGINE_ACCEL * ENGINE_SHARE * cos θ - g``. The main engine's mean acceleration of
   lander and legs is 17.5 u/s² (impulse ``13 * 4/30`` per step on about 4.96 mass
   units; measured 17.3–18.8 on fresh states); the seed's dispersion makes one step's
   impulse vary by ±50 % (uniformly), so its mean over a braking of n steps varies by
   a standard deviation of 29 % / sqrt(n) (9 % for 10 steps, 6 % for 25): 90 % of it is
   counted, 1.1 and 1.7 deviations below the mean. A seed whose dispersion stays lower
   for a whole braking can defeat this; that is one reason it is a model, not a bound.
   Gravity is 10.

The height needed below the lander's centre is the body's deepest corner at any angle
(0.66), the fall while righting, the braking distance and ``MARGIN``; the reach is how
far it drifts meanwhile (its horizontal speed, plus ``LATERAL_ACCEL`` from the engines),
plus the legs' span and ``MARGIN``, widened by one chunk (2 units) because the surface
between two points is the segment joining them, bounded by both its end points.

So ``raise_limit(view, x)`` is, for the surface point at ``x``: within that reach, the
lander's height minus the height needed; elsewhere the world's height. This is a model
of the physics, not a proof about Box2D: ``pifuzz lint --dynamic`` and
``tests/envs/test_lunar_lander_guards.py`` test it on simulated states.
"""

from __future__ import annotations

import math
from typing import Any

from envs.lunar_lander.schema import CHUNK_X, SCALE, H

GRAVITY = 10.0
"""LunarLander-v3's gravity (u/s², downwards)."""
ENGINE_ACCEL = 17.5
"""Mean upward acceleration of the main engine on lander and legs, upright (u/s²)."""
ENGINE_SHARE = 0.9
"""Fraction of the mean thrust counted on (the dispersion's allowance)."""
BRAKE_TILT = 0.5
"""The largest tilt (rad) a braking is counted at; beyond it the lander is righted first."""
SPIN_ACCEL = 4.0
"""Angular acceleration counted on from a side engine (rad/s²)."""
LATERAL_ACCEL = 2.0
"""Horizontal acceleration the engines may add while righting and braking (u/s²)."""
BODY_DEPTH = math.hypot(17 / SCALE, 10 / SCALE)
"""How far below its centre a corner of the body can lie, at any angle (world units)."""
SPAN = 1.0
"""Half the horizontal extent of body and legs (legs at ±20/30, plus the leg boxes)."""
MARGIN = 0.5
"""Clearance kept in height and in reach beyond the model's numbers (world units)."""
CHUNK_WIDTH = CHUNK_X[1] - CHUNK_X[0]


def wrapped(angle: float) -> float:
    """``angle`` in ``[-pi, pi)``: a lander turned by 2 pi is upright."""
    return (float(angle) + math.pi) % (2.0 * math.pi) - math.pi


def effective_tilt(angle: float, spin: float) -> float:
    """The largest tilt the lander reaches before a side engine has stopped its spin."""
    a, w = wrapped(angle), float(spin)
    return abs(a) + (w * w / (2.0 * SPIN_ACCEL) if a * w >= 0 else 0.0)


def righting_time(angle: float, spin: float) -> float:
    """An upper bound on the time the side engines need to bring the effective tilt
    down to ``BRAKE_TILT`` (0 when it is there already; phase 1 of the module
    docstring)."""
    excess = effective_tilt(angle, spin) - BRAKE_TILT
    if excess <= 0.0:
        return 0.0
    return abs(float(spin)) / SPIN_ACCEL + 2.0 * math.sqrt(excess / SPIN_ACCEL)


def brake_accel(tilt: float) -> float:
    """Deceleration of a descent under full main thrust at ``tilt`` (u/s², > 0 below
    about 0.9 rad)."""
    return ENGINE_ACCEL * ENGINE_SHARE * math.cos(tilt) - GRAVITY


def recovery(lander: dict[str, Any]) -> tuple[float, float]:
    """(height needed below the centre, horizontal reach) for righting and braking."""
    angle, spin = lander["angle"], lander["angular_velocity"]
    t_right = righting_time(angle, spin)
    tilt = min(effective_tilt(angle, spin), BRAKE_TILT) if t_right == 0.0 else BRAKE_TILT
    vy = float(lander["vy"])
    fall = max(0.0, -(vy * t_right - 0.5 * GRAVITY * t_right * t_right))
    descent = max(0.0, -(vy - GRAVITY * t_right))
    accel = brake_accel(tilt)
    t_brake = descent / accel
    braking = descent * descent / (2.0 * accel)
    need = BODY_DEPTH + fall + braking + MARGIN
    t = t_right + t_brake
    reach = SPAN + MARGIN + abs(float(lander["vx"])) * t + 0.5 * LATERAL_ACCEL * t * t
    return need, reach


def raise_limit(view: dict[str, Any], x: float) -> float:
    """The highest the surface point at ``x`` may lie after a raise (module docstring),
    in ``[0, H]``: 0 (no raise can pass) where the lander lacks the room to recover."""
    lander = view["lander"]
    need, reach = recovery(lander)
    if abs(float(x) - float(lander["x"])) > reach + CHUNK_WIDTH:
        return H
    return min(max(float(lander["y"]) - need, 0.0), H)


__all__ = ["brake_accel", "effective_tilt", "raise_limit", "recovery", "righting_time",
           "wrapped"]
