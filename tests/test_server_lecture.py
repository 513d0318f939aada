"""Lecture mode: one presenter, read-only followers, and a server that refuses what a follower's
browser sends to change shared state, however it is forged."""

from __future__ import annotations

import logging
import time

import pytest

from tests.server_support import eventually, presenter_and_follower, settle

KEY = "test-key-42"


@pytest.fixture
def lecture(app_factory, clients):
    """A key-mode server with one presenter (entered the key) and one follower."""
    app = app_factory(presenter_key=KEY)
    presenter, follower = presenter_and_follower(app, clients, KEY)
    return app, presenter, follower


def test_followers_get_no_controls_and_a_following_view(lecture):
    app, _presenter, follower = lecture
    assert not follower.has_gui("Pause") and not follower.has_gui("Ribs")
    assert follower.wait_gui("Follow the presenter's camera").value is True
    assert follower.has_gui("Re-sync to the presenter") and follower.has_gui("Presenter key")
    assert "Pause / resume" not in {p["label"] for p in follower.commands.values()}
    assert len(app.presenters()) == 1 and len(app.followers()) == 1
    # Followers get the shared, bounded stream only: no private mesh nodes.
    assert not any(owner for owner, _ in follower.nodes)


def test_a_forged_update_of_the_presenters_control_changes_nothing(lecture, caplog):
    app, presenter, follower = lecture
    pause = presenter.find_gui("Pause")
    speed = presenter.find_gui("Speed (×)")
    ribs = presenter.find_gui("Ribs")
    with caplog.at_level(logging.WARNING, logger="ribcage.lecture"):
        follower.click(pause.uuid)
        follower.set_value(speed.uuid, 0.1)
        follower.set_value(ribs.uuid, False)
        follower.trigger(presenter.find_command("Pause / resume"))
        follower.send("ShareUrlRequest")
        follower.send("GuiFormDirtyMessage", uuid="anything")
        # A scene click is let through (it answers the sender's own quiz or moves its own stylus) and,
        # like everything else here, changes nothing shared.
        follower.send(
            "SceneNodeClickMessage",
            name="/thorax/heart",
            instance_index=None,
            ray_origin=(0, 0, 0),
            ray_direction=(0, 0, 1),
            screen_pos=(0.5, 0.5),
            modifier=None,
            owner="",
        )
        assert eventually(lambda: sum(app.guard.refused.values()) >= 6, 30.0)
        settle(app)
    assert not app.sim.paused and app.sim.speed == 1.0
    assert app.view_state.group_visible("ribs")
    assert app.server._share_tunnel is None
    refusals = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert any("targets control 'Pause'" in text for text in refusals)
    assert any("ShareUrlRequest" in text for text in refusals)


def test_a_follower_cannot_smuggle_other_properties_through_its_own_widgets(lecture):
    app, _presenter, follower = lecture
    follow = follower.find_gui("Follow the presenter's camera")
    follower.send("GuiUpdateMessage", uuid=follow.uuid, updates={"value": False, "update_cb": []})
    assert eventually(lambda: app.guard.refused["GuiUpdateMessage"] >= 1)
    # Its own widgets still work normally.
    follower.set_value(follow.uuid, False)
    assert eventually(lambda: app.sessions[_session_id(app, follower)].follow is False)


def test_shared_actions_are_refused_for_followers_even_if_called_directly(lecture):
    app, _presenter, follower = lecture
    session = app.sessions[_session_id(app, follower)]
    assert app.scheduler.call(lambda: app.actions.run(session, "toggle_pause")) is False
    assert not app.sim.paused and app.actions.refused == 1


def test_the_presenter_key_is_checked_and_rate_limited(lecture):
    app, _presenter, follower = lecture
    key = follower.find_gui("Presenter key")
    button = follower.find_gui("Present")
    follower.set_value(key.uuid, "wrong-key")
    follower.click(button.uuid)
    assert follower.wait_until(
        lambda: any("Wrong key" in e.props.get("_markdown", "") for e in follower.gui.values()), 30.0
    )
    assert not follower.has_gui("Pause")
    follower.set_value(key.uuid, KEY)
    follower.click(button.uuid)
    assert follower.wait_until(lambda: follower.has_gui("Pause"), 30.0)
    assert len(app.presenters()) == 2


def test_followers_follow_the_presenters_camera_and_can_detach(lecture):
    app, presenter, follower = lecture
    before = len(follower.camera_messages)
    presenter.trigger(presenter.find_command("Camera: right view"))
    assert follower.wait_until(lambda: len(follower.camera_messages) - before >= 10, 30.0)
    time.sleep(0.8)
    last = [m for m in follower.camera_messages if m["type"] == "SetCameraPositionMessage"][-1]["position"]
    assert last[0] > 0  # the presenter went to the subject's right (+X); the follower came along
    follower.trigger(follower.find_command("Follow the presenter's camera on / off"))
    session = app.sessions[_session_id(app, follower)]
    assert eventually(lambda: session.follow is False)
    count = len(follower.camera_messages)
    presenter.trigger(presenter.find_command("Camera: left view"))
    time.sleep(1.0)
    assert len(follower.camera_messages) == count  # detached: the follower's own view stays
    follower.click(follower.find_gui("Re-sync to the presenter").uuid)
    assert follower.wait_until(lambda: len(follower.camera_messages) > count, 30.0)


def test_a_loopback_server_lets_every_browser_present(app_factory, clients):
    app = app_factory()
    first, second = clients(app), clients(app)
    assert first.has_gui("Pause") and second.wait_gui("Pause")
    assert app.policy.key is None


def _session_id(app, client) -> int:
    # Sessions are created in connection order; the follower connected last.
    return max(app.sessions) if client is not None else -1
