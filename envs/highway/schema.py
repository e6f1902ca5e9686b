"""State schema of the own Highway domain (paper §8.1).

Two lanes of 100 cells. Lane 0 holds the fast "speed maniacs" (speed 5), lane 1 the slow
"safety freaks" (speed 1); other cars never change lane or speed. The agent drives at
speed 2..4. A car at speed v moves v + 1 cells per step.

A car of a view carries ``_slot``, the slot (and random stream) it occupies: the set's
``identity``, so a diff says which car an operation moved. Nothing is read-only: every
variable is a parameter of the scenario (the clock ``t`` is not part of the view).
"""

from pifuzz_dsl.schema import (
    BoolType,
    HelperParam,
    HelperSignature,
    IntType,
    RecordType,
    SetType,
    StateSchema,
)

N_LANES = 2
ROAD_LENGTH = 100
MAX_CARS = 16

LANE = IntType(lo=0, hi=N_LANES - 1)
CELL = IntType(lo=0, hi=ROAD_LENGTH - 1)

SCHEMA = StateSchema(
    domain="highway",
    doc="The own two-lane Highway: reach cell 100 without sharing a cell with a car.",
    variables={
        "ego": RecordType(fields={"lane": LANE, "cell": CELL, "speed": IntType(lo=2, hi=4)}),
        "cars": SetType(
            element=RecordType(fields={"lane": LANE, "cell": CELL, "speed": IntType(lo=1, hi=5)}),
            max_size=MAX_CARS,
            identity="_slot",
        ),
    },
    helpers={
        "lane_speed": HelperSignature(
            name="lane_speed",
            params=(HelperParam(name="lane", type=LANE),),
            returns=IntType(lo=1, hi=5),
            doc="The constant speed of the traffic in a lane (lane 0: 5, lane 1: 1).",
        ),
        "free": HelperSignature(
            name="free",
            params=(HelperParam(name="lane", type=LANE), HelperParam(name="cell", type=CELL)),
            returns=BoolType(),
            doc="True when no car occupies the cell.",
        ),
    },
)
