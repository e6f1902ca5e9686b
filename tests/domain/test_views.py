"""View validation and diffs, tested on generated schemas (``view_gen``): every valid view
is accepted, every single breaking change is rejected at the path where it was made, and
a diff applied to the old view gives the edited one back."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.highway.schema import SCHEMA as HIGHWAY
from pifuzz_dsl.domain import ViewError, diff_views, validate_view
from pifuzz_dsl.engine.adapter import CandidateRejected
from pifuzz_dsl.schema import IntType, RecordType, SetType, StateSchema
from tests.domain.view_gen import edits, mutations, normalised, schemas, views

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@SETTINGS
@given(st.data())
def test_every_valid_view_is_accepted_and_diffs_empty_against_itself(data: st.DataObject) -> None:
    schema = data.draw(schemas())
    view = data.draw(views(schema))
    validate_view(schema, view)
    assert diff_views(schema, view, copy.deepcopy(view)).empty


@SETTINGS
@given(st.data())
def test_every_breaking_change_is_rejected_at_its_path(data: st.DataObject) -> None:
    schema = data.draw(schemas())
    view = data.draw(views(schema))
    m = data.draw(mutations(schema, view))
    with pytest.raises(ViewError) as caught:
        diff_views(schema, view, m.view)
    assert caught.value.path == m.path, (m.rule, caught.value.reason)
    assert isinstance(caught.value, CandidateRejected)
    assert caught.value.reason.startswith(m.path + ": ")


@SETTINGS
@given(st.data())
def test_diff_then_apply_gives_the_edited_view(data: st.DataObject) -> None:
    schema = data.draw(schemas())
    view = data.draw(views(schema))
    edited = data.draw(edits(schema, view))
    diff = diff_views(schema, view, edited)
    assert normalised(diff.apply(view), schema) == normalised(edited, schema)
    assert diff.empty == (normalised(view, schema) == normalised(edited, schema))
    for change in diff.changes:
        assert change.old != change.new or change.old is not change.new


def test_shipped_view_fixture_fits_its_schema() -> None:
    view = json.loads((FIXTURES / "views" / "highway_view.json").read_text())
    validate_view(HIGHWAY, view)


IDS = StateSchema(domain="ids", variables={
    "cars": SetType(element=RecordType(fields={"id": IntType(lo=0, hi=9),
                                               "x": IntType(lo=0, hi=9, readonly=True)}),
                    max_size=4, identity="id"),
})


def test_an_identity_set_reports_which_element_changed() -> None:
    old = {"cars": [{"id": 1, "x": 2}, {"id": 4, "x": 5}]}
    new = {"cars": [{"id": 4, "x": 5}, {"id": 7, "x": 0}]}
    diff = diff_views(IDS, old, new)
    (change,) = diff.sets
    assert change.path == "cars"
    assert change.removed == ({"id": 1, "x": 2},)
    assert change.added == ({"id": 7, "x": 0},)  # a new element's read-only field is free
    assert change.changed == ()
    with pytest.raises(ViewError, match=r"^cars\[0\]\.x: is read-only"):
        diff_views(IDS, old, {"cars": [{"id": 1, "x": 3}]})


def test_a_bool_is_not_an_int_nor_an_int_a_bool() -> None:
    schema = StateSchema(domain="t", variables={"n": IntType(lo=0, hi=1)})
    with pytest.raises(ViewError, match="not an int"):
        validate_view(schema, {"n": True})


def test_an_identity_must_name_an_element_field() -> None:
    element = RecordType(fields={"x": IntType(lo=0, hi=1)})
    with pytest.raises(ValueError, match="not a field"):
        SetType(element=element, max_size=2, identity="slot")
    assert SetType(element=element, max_size=2, identity="_slot").identity == "_slot"


def test_default_marks_are_left_out_of_serialised_schemas() -> None:
    """Schemas and IRs written before the marks existed hash as they did."""
    t = SetType(element=RecordType(fields={"x": IntType(lo=0, hi=1)}), max_size=2)
    assert t.model_dump() == {"kind": "set", "element": {"kind": "record", "fields": {
        "x": {"kind": "int", "lo": 0, "hi": 1}}}, "max_size": 2}
    marked = SetType(element=RecordType(fields={"x": IntType(lo=0, hi=1, readonly=True)}),
                     max_size=2, identity="_slot")
    assert SetType.model_validate(marked.model_dump()) == marked
    assert SetType.model_validate_json(marked.model_dump_json()) == marked
