"""State schema of BipedalWalker-v3 (paper §8.3; normal, not hardcore, terrain).

Units are Box2D world units (gymnasium's ``VIEWPORT / SCALE``): positions in units,
velocities in units/s, angles in radians, angular velocity in rad/s, not the
observation's normalised units. The walker's bounds come from the observation space's
bounds converted back to world units.

The terrain is the ground profile: 200 points ``terrain[i] = {x, y}`` with
``x = i * 14/30`` (0 .. 92.9), joined by edges. In normal mode gymnasium's terrain is
"grass" only: the first ``TERRAIN_STARTPAD = 20`` points are flat at
``TERRAIN_HEIGHT = 3.33``, after that ``y`` follows a damped random walk around it (in
practice within about 1.5 .. 5.5). The walker starts at ``x = 4.67`` and the run succeeds
when the hull passes ``x = FINISH_X = 88.67``.

Read-only variables (marked ``readonly``, so the schema rejects a view that changes
them): ``walker`` and ``terrain[i].x`` are results of replaying the episode. A spec edits
``terrain[i].y`` only, and must keep the edit beyond the walker's reach: a change the
walker touched during the replayed prefix is rejected. The walker's legs reach about
``LEG_REACH = 2.3`` units below and ``HULL_HALF_LENGTH = 1.2`` units around the hull
centre; its lidar sees ``LIDAR_RANGE = 5.33`` units ahead.
"""

from pifuzz_dsl.schema import FloatType, ListType, RecordType, StateSchema

FPS = 50
SCALE = 30.0
VIEWPORT_W = 600
VIEWPORT_H = 400
H = VIEWPORT_H / SCALE
TERRAIN_STEP = 14 / SCALE
TERRAIN_LENGTH = 200
TERRAIN_HEIGHT = VIEWPORT_H / SCALE / 4
TERRAIN_GRASS = 10
TERRAIN_STARTPAD = 20
TERRAIN_X = tuple(i * TERRAIN_STEP for i in range(TERRAIN_LENGTH))
FINISH_X = (TERRAIN_LENGTH - TERRAIN_GRASS) * TERRAIN_STEP
START_X = TERRAIN_STEP * TERRAIN_STARTPAD / 2
LEG_REACH = 2 * 34 / SCALE
HULL_HALF_LENGTH = 34 / SCALE
LIDAR_RANGE = 160 / SCALE

_OBS_ANGLE, _OBS_SPEED = 3.141592653589793, 5.0
"""Observation-space bounds of the hull angle and of the scaled speeds."""

VX_MAX = _OBS_SPEED * FPS / (0.3 * VIEWPORT_W / SCALE)
VY_MAX = _OBS_SPEED * FPS / (0.3 * VIEWPORT_H / SCALE)
OMEGA_MAX = _OBS_SPEED * FPS / 2.0
X_MAX = TERRAIN_LENGTH * TERRAIN_STEP

SCHEMA = StateSchema(
    domain="bipedal_walker",
    doc=(
        "BipedalWalker-v3 (normal terrain). Failure: the hull touches the ground or the walker "
        "walks off the left edge; success: the hull passes FINISH_X; truncation: 1600 steps. "
        "World units; walker and terrain x are read-only."
    ),
    variables={
        "walker": RecordType(
            fields={
                "x": FloatType(lo=0.0, hi=X_MAX),
                "y": FloatType(lo=0.0, hi=2 * H),
                "angle": FloatType(lo=-_OBS_ANGLE, hi=_OBS_ANGLE),
                "vx": FloatType(lo=-VX_MAX, hi=VX_MAX),
                "vy": FloatType(lo=-VY_MAX, hi=VY_MAX),
                "angular_velocity": FloatType(lo=-OMEGA_MAX, hi=OMEGA_MAX),
            },
            readonly=True,
        ),
        "terrain": ListType(
            element=RecordType(
                fields={
                    "x": FloatType(lo=0.0, hi=X_MAX, readonly=True),
                    "y": FloatType(lo=0.0, hi=H),
                }
            ),
            length=TERRAIN_LENGTH,
        ),
    },
)
