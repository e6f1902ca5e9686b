"""State schema of highway-env's ``highway-fast-v0``, configured with 2 lanes.

Numbers from highway-env 1.12's sources: the road is ``straight_road_network`` (length
10 000 m, speed limit 30 m/s); every vehicle is 5 m long and its speed is clipped to
``Vehicle.MIN_SPEED .. MAX_SPEED`` = -40 .. 40 m/s (controlled vehicles aim at 20, 25 or
30 m/s, traffic starts at 0.7–0.8 of the limit). ``highway-fast-v0`` has 20 vehicles by
default; the pifuzz adapter configures 2 lanes and 10 vehicles (the size measured in
DESIGN.md §6), and a view may hold up to ``MAX_VEHICLES`` once operations add some.

A view: ``ego = {lane, x, speed}`` and ``vehicles = [{lane, x, speed}, ...]`` with ``x``
the longitudinal position in metres along the road and ``lane`` the lane index (0 is
the leftmost lane). Other fields of a vehicle (heading, target speed, IDM parameters)
stay in the adapter's state and in ``_``-prefixed keys: ``_id``, a vehicle's stable id,
is the set's ``identity``, so a diff says which vehicle an operation moved. Nothing is
read-only: a state is a snapshot, every variable a parameter of the scenario.
"""

from pifuzz_dsl.schema import (
    BoolType,
    FloatType,
    HelperParam,
    HelperSignature,
    IntType,
    RecordType,
    SetType,
    StateSchema,
)

ENV_ID = "highway-fast-v0"
N_LANES = 2
ROAD_LENGTH = 10_000.0
VEHICLE_LENGTH = 5.0
MIN_SPEED, MAX_SPEED = -40.0, 40.0
VEHICLES_COUNT = 10
MAX_VEHICLES = 16

LANE = IntType(lo=0, hi=N_LANES - 1)
POSITION = FloatType(lo=0.0, hi=ROAD_LENGTH)
SPEED = FloatType(lo=MIN_SPEED, hi=MAX_SPEED)
VEHICLE = RecordType(fields={"lane": LANE, "x": POSITION, "speed": SPEED})

SCHEMA = StateSchema(
    domain="highway_env",
    doc=(
        "highway-env highway-fast-v0 with 2 lanes: drive fast without colliding. Failure: "
        "the ego vehicle crashes; success: the episode's duration passes without a crash."
    ),
    variables={
        "ego": VEHICLE,
        "vehicles": SetType(element=VEHICLE, max_size=MAX_VEHICLES, identity="_id"),
    },
    helpers={
        "free": HelperSignature(
            name="free",
            params=(HelperParam(name="lane", type=LANE), HelperParam(name="x", type=POSITION)),
            returns=BoolType(),
            doc="True when no vehicle (nor the ego) in the lane is within two vehicle "
            "lengths (10 m) of position x.",
        ),
    },
)
