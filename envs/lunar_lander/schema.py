"""State schema of LunarLander-v3 (paper §8.2), in the simulator's world units.

Units are Box2D world units (gymnasium's ``VIEWPORT / SCALE``): the world is
``W = 20`` wide and ``H = 13.33`` high, positions in units, velocities in units/s, angles
in radians, angular velocity in rad/s. These are *not* the observation's normalised
units; the adapter converts. Bounds of the lander come from the observation space's
bounds converted back to world units.

The terrain is the surface the lander collides with: 11 points ``terrain[i]`` at
``x = 2 i`` joined by 10 edges. In ``reset`` gymnasium draws 12 raw heights
``U(0, H/2)``, forces raw heights 3..7 to ``H/4`` and smooths,
``surface[i] = 0.33 (raw[i-1] + raw[i] + raw[i+1])`` (``raw[-1]`` wraps to ``raw[11]``),
so an unmodified surface lies in ``0 .. 0.99 H/2`` and the helipad (points 4, 5, 6,
between ``x = 8`` and ``x = 12``) is flat at ``0.99 * helipad_y``. A view holds the
*surface* heights (what a spec reasons about: clearance, contact); the raw draws are an
implementation detail the adapter keeps so that all other random draws are unchanged.

Read-only variables (marked ``readonly``, so the schema rejects a view that changes
them): ``lander`` and ``terrain[i].x`` are results of replaying the episode, not
parameters. ``helipad_y`` follows the pad: the adapter sets it to
``terrain[5].height / 0.99`` when the pad moves, which keeps the observed height
(measured from the pad) the real one. A view must keep the pad level (``terrain[4..6]``
equal); ``helipad_y`` in a view may be left untouched or set to that value, anything else
is rejected (the adapter's checks: the schema cannot say either).
"""

from pifuzz_dsl.schema import (
    BoolType,
    FloatType,
    HelperParam,
    HelperSignature,
    ListType,
    RecordType,
    StateSchema,
)

FPS = 50
SCALE = 30.0
W = 600 / SCALE
"""World width (20 units)."""
H = 400 / SCALE
"""World height (13.33 units); the lander starts at ``y = H``."""
CHUNKS = 11
CHUNK_X = tuple(W / (CHUNKS - 1) * i for i in range(CHUNKS))
HELIPAD_CHUNKS = (CHUNKS // 2 - 1, CHUNKS // 2, CHUNKS // 2 + 1)
"""Surface points 4, 5, 6: the flat pad between the flags."""
HELIPAD_Y = H / 4
SMOOTH = 0.33
"""gymnasium's smoothing factor; the pad surface is ``3 * SMOOTH * helipad_y``."""
LEG_DOWN = 18 / SCALE

_OBS_X, _OBS_Y, _OBS_V, _OBS_W = 2.5, 2.5, 10.0, 10.0
"""Observation-space bounds (gymnasium 1.x) of y, velocities and angular velocity."""

LANDER_Y_MAX = _OBS_Y * (H / 2) + HELIPAD_Y + LEG_DOWN
VX_MAX = _OBS_V * FPS / (W / 2)
VY_MAX = _OBS_V * FPS / (H / 2)
OMEGA_MAX = _OBS_W * FPS / 20.0
ANGLE_MAX = 6.283185307179586

SCHEMA = StateSchema(
    domain="lunar_lander",
    doc=(
        "LunarLander-v3 (discrete actions). Failure: the lander body touches the ground or "
        "leaves the screen sideways; success: the lander comes to rest (Box2D sleep); "
        "truncation: 1000 steps. World units; lander and terrain x are read-only."
    ),
    variables={
        "lander": RecordType(
            fields={
                "x": FloatType(lo=0.0, hi=W),
                "y": FloatType(lo=0.0, hi=LANDER_Y_MAX),
                "vx": FloatType(lo=-VX_MAX, hi=VX_MAX),
                "vy": FloatType(lo=-VY_MAX, hi=VY_MAX),
                "angle": FloatType(lo=-ANGLE_MAX, hi=ANGLE_MAX),
                "angular_velocity": FloatType(lo=-OMEGA_MAX, hi=OMEGA_MAX),
                "left_leg_contact": BoolType(),
                "right_leg_contact": BoolType(),
            },
            readonly=True,
        ),
        "terrain": ListType(
            element=RecordType(
                fields={
                    "x": FloatType(lo=0.0, hi=W, readonly=True),
                    "height": FloatType(lo=0.0, hi=H),
                }
            ),
            length=CHUNKS,
        ),
        "helipad_y": FloatType(lo=0.0, hi=H / SMOOTH / 3),
    },
    helpers={
        "raise_limit": HelperSignature(
            name="raise_limit",
            params=(HelperParam(name="x", type=FloatType(lo=0.0, hi=W)),),
            returns=FloatType(lo=0.0, hi=H),
            doc=(
                "The highest the surface point at x may lie after a raise: within the "
                "lander's reach while it rights itself and brakes, its height minus the "
                "room that needs; elsewhere the world's height (envs/lunar_lander/guards.py)."
            ),
        ),
    },
)
