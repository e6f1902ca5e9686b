from matplotlib.image import imread

from pifuzz_dsl.engine.adapter import Outcome
from pifuzz_dsl.engine.rollout import single_rollout
from pifuzz_dsl.reports.replay_render import (
    Frame,
    RunToRender,
    pick_frames,
    reenact,
    render_replay,
)
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, ToyState

STATE = ToyState(lane=1, cell=0, t=0, obstacles=frozenset({(1, 3), (2, 6), (0, 8)}))


def test_reenacting_recorded_actions_reaches_the_recorded_outcome():
    adapter = ToyAdapter()
    run = single_rollout(adapter, GreedyToyPolicy().act, STATE, 11)
    replay = reenact(ToyAdapter(), STATE, 11, run.actions)
    assert replay.outcome is run.outcome
    assert len(replay.frames) == run.steps + 1
    assert [f.step for f in replay.frames] == list(range(run.steps + 1))
    assert (replay.frames[0].image == adapter.render(STATE)).all()


def test_pick_frames_spaces_evenly_and_keeps_both_ends():
    frames = [Frame(i, None) for i in range(20)]
    picked = [f.step for f in pick_frames(frames, 8)]
    assert len(picked) == 8 and picked[0] == 0 and picked[-1] == 19
    assert picked == sorted(set(picked))
    assert [f.step for f in pick_frames(frames[:5], 8)] == [0, 1, 2, 3, 4]


def test_render_writes_a_two_row_png(tmp_path):
    adapter = ToyAdapter()
    act = GreedyToyPolicy().act
    harder = ToyState(1, 0, 0, STATE.obstacles | {(2, 2)})
    rows = [
        RunToRender("bug", STATE, 11, single_rollout(adapter, act, STATE, 11)),
        RunToRender("witness", harder, 11, single_rollout(adapter, act, harder, 11)),
    ]
    replays = render_replay(adapter, rows, tmp_path / "pic" / "r.png", "a title")
    assert [r.outcome for r in replays] == [row.run.outcome for row in rows]
    assert all(r.outcome in set(Outcome) for r in replays)
    image = imread(tmp_path / "pic" / "r.png")
    assert image.shape[0] > 150 and image.shape[1] > 600
    # the agent's red cell appears in the picture
    rgb = (image[..., :3] * 255).round()
    assert ((rgb[..., 0] > 200) & (rgb[..., 1] < 30) & (rgb[..., 2] < 30)).sum() > 20
