"""The stylus in the viewer, over viser's protocol: a Shift+drag on an organ presses it; only presenters dent."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from server.view_state import CHEST_WALL_GROUPS
from tests.server_support import eventually, presenter_and_follower, settle

KEY = "stylus-test-key"


def _hide_chest_wall(app) -> None:
    app.scheduler.call(lambda: app.set_view_state(app.view_state.with_changes(hidden_groups=CHEST_WALL_GROUPS)))


def _lung_node(tier) -> str:
    return next(handle.name for handle, organ_id, _ in tier.part_handles() if organ_id == "lung_R")


def _drag(client, phase: str, node: str, owner: str, screen=(0.5, 0.5), modifier="shift") -> None:
    client.send(
        "SceneNodeDragMessage",
        phase=phase,
        name=node,
        instance_index=None,
        start_position=(0.0, 0.0, 0.0),
        start_screen_pos=screen,
        end_position=(0.0, 0.0, 0.0),
        end_screen_pos=screen,
        button="left",
        modifier=modifier,
        owner=owner,
    )


def _aim_at_the_right_lung(app, client, session_id: int) -> None:
    centre = app.stylus.desk.surfaces.positions("lung_R").mean(axis=0)
    eye = centre + np.array([0.5, 0.0, 0.0])
    client.send_camera(eye, centre)
    assert eventually(lambda: np.allclose(app.sessions[session_id].client.camera.position, eye, atol=1e-6))


def _markdowns(client) -> list[str]:
    return [element.props.get("_markdown", "") for element in client.gui.values()]


def test_a_presenters_shift_drag_presses_the_lung_names_it_and_lifts(app_factory, clients):
    app = app_factory()
    client = clients(app)
    (session_id,) = app.sessions
    _hide_chest_wall(app)
    _aim_at_the_right_lung(app, client, session_id)
    node = _lung_node(app.sessions[session_id].tier)
    _drag(client, "start", node, owner=str(session_id))
    assert eventually(lambda: app.stylus.desk.stroking(session_id))
    assert eventually(lambda: "lung_R" in app.sim.bus.latest().undented, 30.0)
    assert client.wait_until(lambda: any("Touching **Right lung**" in text for text in _markdowns(client)), 30.0)
    contact = app.stylus.desk.contact(session_id)
    assert contact.organ_id == "lung_R" and np.linalg.norm(contact.force) > 0
    _drag(client, "update", node, owner=str(session_id), screen=(0.52, 0.5))
    _drag(client, "end", node, owner=str(session_id), screen=(0.52, 0.5))
    assert eventually(lambda: not app.stylus.desk.stroking(session_id))
    assert eventually(lambda: app.sim.bus.latest().undented == {}, 30.0)


def test_a_plain_drag_is_left_to_the_camera(app_factory, clients):
    app = app_factory()
    client = clients(app)
    (session_id,) = app.sessions
    _hide_chest_wall(app)
    _aim_at_the_right_lung(app, client, session_id)
    _drag(client, "start", _lung_node(app.sessions[session_id].tier), owner=str(session_id), modifier=None)
    settle(app)
    assert not app.stylus.desk.stroking(session_id)


@pytest.fixture
def lecture(app_factory, clients):
    """A key-mode server with one presenter (entered the key) and one follower."""
    app = app_factory(presenter_key=KEY)
    presenter, follower = presenter_and_follower(app, clients, KEY)
    return app, presenter, follower


def test_a_students_stylus_feels_the_lung_without_denting_it_for_the_class(lecture):
    app, _presenter, follower = lecture
    student = app.followers()[0].id
    # A following browser's camera is the presenter's; this student looks for itself.
    follower.set_value(follower.wait_gui("Follow the presenter's camera").uuid, False)
    assert eventually(lambda: app.sessions[student].follow is False)
    _hide_chest_wall(app)
    _aim_at_the_right_lung(app, follower, student)
    _drag(follower, "start", _lung_node(app.broadcast), owner="")
    assert eventually(lambda: app.stylus.desk.stroking(student))
    assert eventually(lambda: app.stylus.desk.contact(student).touching, 30.0)
    assert follower.wait_until(lambda: any("Touching **Right lung**" in text for text in _markdowns(follower)), 30.0)
    for _ in range(20):
        assert app.sim.bus.latest().undented == {}
        assert app.sim.thorax.pressing == ()
        settle(app)
    _drag(follower, "end", _lung_node(app.broadcast), owner="")
    assert eventually(lambda: not app.stylus.desk.stroking(student))


def test_a_lessons_scripted_touch_presses_the_organ_for_everyone_then_lifts(app_factory, clients):
    app = app_factory()
    clients(app)
    _hide_chest_wall(app)
    app.scripted_touch(SimpleNamespace(organ="lung_R", at="centre", depth_mm=5.0, duration_s=0.5))
    assert eventually(lambda: "lung_R" in app.sim.bus.latest().undented, 30.0)
    assert eventually(lambda: app.sim.bus.latest().undented == {}, 30.0)
    assert app.stylus.lesson_view is not None  # drawn in the shared scene, for every browser


def test_a_scripted_touch_on_an_unknown_organ_is_refused_by_name(app_factory):
    app = app_factory()
    with pytest.raises(ValueError, match="scripted touch: unknown organ 'lung_Q'"):
        app.stylus.scripted_touch(SimpleNamespace(organ="lung_Q", at="centre", depth_mm=5.0, duration_s=0.5))


def test_self_paced_students_are_not_offered_a_stylus_that_would_miss_what_they_see(app_factory, clients, tmp_path):
    from tests.lesson_support import markdown_with, setup_for

    app = app_factory(lessons=setup_for(tmp_path, self_paced=True, max_students=2))
    client = clients(app)
    assert client.wait_until(lambda: bool(markdown_with(client, "step 1 of 5")), 30.0)
    settle(app)
    assert app.stylus.views == {}
    assert not markdown_with(client, "Hold **Shift** and drag")
