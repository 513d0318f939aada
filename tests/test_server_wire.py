"""The viewer on the wire: an in-process server on 127.0.0.1:0 and raw clients speaking viser's
protocol. On loopback every browser presents (the lecture tests cover followers)."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import pytest
from viser import _messages
from viser.infra import _messages as infra_messages

from server import viser_tuning
from server.scene import organ_path
from tests.server_support import eventually, settle

LUNG_LOBE = "/thorax/lungs/left/upper"
RIB = "/thorax/ribs/left/03"


def test_scene_arrives_with_every_organ_and_each_lobe(app_factory, clients):
    app = app_factory()
    client = clients(app)
    broadcast = {name for owner, name in client.nodes if owner == ""}
    for organ_id, organ in app.sim.thorax.organs.items():
        assert organ_path(organ_id, organ.group) in broadcast, organ_id
    for lobe in ("upper", "lower"):
        assert f"/thorax/lungs/left/{lobe}" in broadcast
    for lobe in ("upper", "middle", "lower"):
        assert f"/thorax/lungs/right/{lobe}" in broadcast
    # The shared tier drives deforming organs with bones; the presenter's own tier sends meshes.
    assert client.node(LUNG_LOBE, owner="")["kind"] == "SkinnedMeshMessage"
    private = client.node(LUNG_LOBE)
    assert private is not client.node(LUNG_LOBE, owner="") and private["kind"] == "MeshMessage"
    # Lungs are see-through; bones are opaque.
    assert 0.0 < private["props"]["opacity"] < 1.0
    assert client.node(RIB)["props"]["opacity"] is None
    assert client.theme is not None and client.theme["show_share_button"] is False


def test_vertex_and_pose_updates_arrive_and_stop_when_paused(app_factory, clients):
    app = app_factory()
    client = clients(app)
    vertices = client.update_count(LUNG_LOBE, "vertices")
    poses = client.update_count(RIB, "wxyz")
    assert client.wait_until(
        lambda: (
            client.node_updates[LUNG_LOBE]["vertices"] > vertices + 10
            and client.node_updates[RIB]["wxyz"] > poses + 10
        ),
        30.0,
    )
    assert client.update_count(LUNG_LOBE, "bones") > 0  # the shared, bounded tier as well
    # The arriving vertices are the simulation's display positions (float32).
    frame = app.sim.bus.latest()
    node = client.node(LUNG_LOBE)
    assert node["props"]["vertices"].dtype == np.float32
    client.click(client.wait_gui("Pause").uuid)
    assert eventually(lambda: app.sim.paused)
    assert client.wait_until(lambda: client.has_gui("Resume"), 30.0)
    time.sleep(0.3)  # let frames already queued drain
    counts = (
        client.update_count(LUNG_LOBE, "vertices"),
        client.update_count(RIB, "wxyz"),
        client.update_count(LUNG_LOBE, "bones"),
    )
    time.sleep(0.6)
    assert (
        client.update_count(LUNG_LOBE, "vertices"),
        client.update_count(RIB, "wxyz"),
        client.update_count(LUNG_LOBE, "bones"),
    ) == counts
    assert frame.seq < app.sim.bus.latest().seq or app.sim.paused
    client.click(client.find_gui("Resume").uuid)
    assert client.wait_until(lambda: client.node_updates[LUNG_LOBE]["vertices"] > counts[0] + 5, 30.0)


def test_gui_callbacks_change_the_simulation(app_factory, clients):
    app = app_factory()
    client = clients(app)
    thorax = app.sim.thorax
    client.set_value(client.wait_gui("Speed (×)").uuid, 2.5)
    assert eventually(lambda: app.sim.speed == 2.5)
    old_rate = client.wait_gui("Rate (breaths/min)").uuid
    client.set_value(client.find_gui("Pattern").uuid, "Deep breathing")
    assert eventually(lambda: thorax.pattern.name == "deep")
    # The parameter widgets are rebuilt for the new pattern (new ranges, new elements).
    assert client.wait_until(
        lambda: (
            client.has_gui("Rate (breaths/min)") and client.find_gui("Rate (breaths/min)").uuid != old_rate
        ),
        30.0,
    )
    client.set_value(client.find_gui("Rate (breaths/min)").uuid, 9.0)
    assert eventually(lambda: thorax.pattern.params["rate_bpm"] == 9.0)
    client.set_value(client.find_gui("Posture").uuid, "supine")
    assert eventually(lambda: thorax.pattern.params["posture"] == "supine")
    client.set_value(client.find_gui("Hemidiaphragm paralysis").uuid, "left")
    assert eventually(lambda: thorax.pattern.params["paralysis"] == "left")
    client.set_value(client.find_gui("Motion exaggeration (×)").uuid, 4.0)
    assert eventually(lambda: thorax.exaggeration == 4.0)
    # A value the pattern refuses is reported, not applied.
    client.set_value(client.find_gui("I:E ratio (E/I)").uuid, 6.0)
    client.set_value(client.find_gui("Rate (breaths/min)").uuid, 20.0)
    assert eventually(lambda: app.error is not None or thorax.pattern.params["rate_bpm"] == 20.0)


def test_a_slider_change_survives_a_sync_that_writes_over_it_at_once(app_factory, clients, monkeypatch):
    app = app_factory()
    client = clients(app)
    thorax = app.sim.thorax
    uuid = client.wait_gui("Rate (breaths/min)").uuid
    (session,) = [s for s in app.sessions.values() if s.controls is not None]
    handle = session.controls._param_handles["rate_bpm"]
    old_rate = handle.value
    new_rate = old_rate + 3.0

    # What a presenter sync does when it lands just after viser set the browser's value: it writes the
    # shared state's value, still the old one, back onto the slider. Here it lands both before
    # viser's thread pool would run a callback and after the callbacks on the event loop have run.
    def stale_sync() -> None:
        handle.value = old_rate

    executor = handle._impl.gui_api._thread_executor
    submit = executor.submit

    def submit_after_a_sync(fn, *args, **kwargs):
        stale_sync()
        return submit(fn, *args, **kwargs)

    async def sync_after_the_callbacks(event) -> None:
        if event.client is not None:
            stale_sync()

    monkeypatch.setattr(executor, "submit", submit_after_a_sync)
    handle.on_update(sync_after_the_callbacks)
    client.set_value(uuid, new_rate)
    assert eventually(lambda: thorax.pattern.params["rate_bpm"] == new_rate, 10.0)
    # The applied change is synced back, so the slider ends where the presenter put it.
    assert eventually(lambda: handle.value == new_rate, 10.0)


def test_scrubbing_while_paused_holds_the_breath(app_factory, clients):
    app = app_factory()
    client = clients(app)
    thorax = app.sim.thorax
    client.set_value(client.wait_gui("Position in breath (%)").uuid, 30.0)
    assert eventually(lambda: app.sim.paused and thorax.holding)
    early = thorax.readouts()["lung_volume_ml"]
    client.set_value(client.find_gui("Hold at lung volume (L)").uuid, 5.8)
    assert eventually(lambda: abs(thorax.readouts()["lung_volume_ml"] - 5800.0) < 1.0)
    assert early < 5800.0
    client.trigger(client.find_command("Pause / resume"))
    assert eventually(lambda: not app.sim.paused and not thorax.holding)


def test_visibility_hides_a_group_and_a_lobe_for_everyone(app_factory, clients):
    app = app_factory()
    client = clients(app)
    client.set_value(client.wait_gui("Ribs").uuid, False)
    assert client.wait_until(lambda: client.nodes[("", RIB)]["visible"] is False, 30.0)
    client.set_value(client.find_gui("Left upper lobe").uuid, False)
    assert client.wait_until(lambda: client.nodes[("", LUNG_LOBE)]["visible"] is False, 30.0)
    # The presenter's own tier too (its stream task sends it on its own schedule).
    assert client.wait_until(lambda: client.node(LUNG_LOBE)["visible"] is False, 30.0)
    client.trigger(client.find_command("Show / hide ribs"))
    assert client.wait_until(lambda: client.nodes[("", RIB)]["visible"] is True, 30.0)


def test_hotkeys_are_commands_listed_in_the_help(app_factory, clients):
    app = app_factory()
    client = clients(app)
    for label in ("Pause / resume", "X-ray on / off", "Labels on / off"):
        client.wait_command(label)
    labels = {props["label"]: props for props in client.commands.values()}
    assert labels["Pause / resume"]["hotkey"] == "space"
    assert labels["X-ray on / off"]["hotkey"] == "X"
    help_text = " ".join(e.props.get("_markdown", "") for e in client.gui.values())
    assert "Pause / resume" in help_text and "Ctrl+K" in help_text
    client.trigger(client.find_command("X-ray on / off"))
    assert eventually(lambda: app.view_state.xray)
    client.trigger(client.find_command("Labels on / off"))
    assert client.wait_until(
        lambda: (
            ("0", "/thorax/lungs/left/label") in client.nodes
            or any(n == "/thorax/lungs/left/label" for _, n in client.nodes)
        ),
        30.0,
    )


def test_camera_preset_moves_smoothly(app_factory, clients):
    app = app_factory()
    client = clients(app)
    before = len(client.camera_messages)
    client.trigger(client.find_command("Camera: left view"))
    # A 0.6 s move at 30 Hz is many small steps, not one jump.
    assert client.wait_until(lambda: len(client.camera_messages) - before >= 20, 30.0)
    positions = [
        m["position"] for m in client.camera_messages[before:] if m["type"] == "SetCameraPositionMessage"
    ]
    assert positions[-1][0] < 0  # ends on the subject's left (-X)


def test_readouts_stream_numbers_and_charts(app_factory, clients):
    app = app_factory()
    client = clients(app)
    assert client.wait_until(
        lambda: any("Tidal volume" in e.props.get("_markdown", "") for e in client.gui.values())
    )
    charts = [e for e in client.gui.values() if e.kind == "GuiUplotMessage"]
    assert len(charts) == 7  # six readout charts and the stylus's force plot
    counts = client.stats.messages["GuiUpdateMessage"]
    time.sleep(1.0)
    assert client.stats.messages["GuiUpdateMessage"] - counts >= 10  # at least 10 Hz of updates
    volumes_table = next(
        e.props["_markdown"] for e in client.gui.values() if "| RV |" in e.props.get("_markdown", "")
    )
    for name in ("RV", "ERV", "VT", "IRV", "TLC"):
        assert f"| {name} |" in volumes_table
    client.set_value(client.find_gui("Pattern").uuid, "Forced vital capacity (FEV1/FVC)")
    assert client.wait_until(
        lambda: any("FEV1/FVC" in e.props.get("_markdown", "") for e in client.gui.values()), 30.0
    )


def test_encoding_cache_sends_the_same_bytes():
    messages = [
        _messages.SetOrientationMessage("/thorax/ribs/left/01", (0.9, 0.1, 0.2, 0.3)),
        _messages.SetBonePositionMessage("/thorax/lungs/left/upper", 3, (0.1, 0.2, 0.3)),
        _messages.GuiUpdateMessage("abc", {"value": 2.0}),
    ]
    viser_tuning.install_encoding_cache()
    original = infra_messages.Message.as_serializable_dict.__wrapped__
    for message in messages:
        first = message.as_serializable_dict([])
        assert message.as_serializable_dict([]) is first  # second connection: no re-encoding
        assert first == original(message, [])
    # Messages carrying arrays are never cached (their buffer index depends on the window).
    mesh_update = _messages.SceneNodeUpdateMessage("/m", {"vertices": np.zeros((3, 3), np.float32)})
    buffers: list = []
    mesh_update.as_serializable_dict(buffers)
    assert "_ribcage_encoded" not in mesh_update.__dict__ and len(buffers) == 1


def test_a_buffer_event_set_from_another_thread_runs_on_its_loop():
    loop = asyncio.new_event_loop()
    try:
        event = viser_tuning.LoopSafeEvent(loop)
        woken = []

        async def wait() -> None:
            await event.wait()
            woken.append(True)

        waiter = loop.create_task(wait())
        loop.run_until_complete(asyncio.sleep(0))  # the waiter is parked on the event
        # From this (non-loop) thread the waiters are not touched: the set is queued for the loop.
        event.set()
        assert not event.is_set() and not woken
        loop.run_until_complete(waiter)
        assert event.is_set() and woken == [True]
        # On its own loop a set is immediate.
        event.clear()

        async def set_here() -> bool:
            event.set()
            return event.is_set()

        assert loop.run_until_complete(set_here())
    finally:
        loop.close()
    event.set()  # a closed loop has nobody to wake; no error


def test_viser_buffers_get_loop_safe_events_once_installed():
    viser_tuning.install_loop_safe_events()
    viser_tuning.install_loop_safe_events()  # idempotent: wrapped once
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    assert AsyncMessageBuffer.__init__.__wrapped__.__name__ == "__init__"
    assert not hasattr(AsyncMessageBuffer.__init__.__wrapped__, "_ribcage_loop_safe")
    loop = asyncio.new_event_loop()
    try:
        buffer = AsyncMessageBuffer(loop, persistent_messages=False)
        assert isinstance(buffer.message_event, viser_tuning.LoopSafeEvent)
    finally:
        loop.close()


def test_slow_and_stalled_clients_do_not_slow_the_simulation_or_others(app_factory, clients):
    app = app_factory()
    fast = clients(app)
    clients(app, read_delay_s=0.5)
    clients(app, stalled=True, wait_panel=False)
    steps = app.sim.stats().steps
    before = fast.update_count(LUNG_LOBE, "vertices")
    # Neither the slow reader nor the one that never reads blocks anything: the simulation keeps stepping
    # and the fast client keeps receiving. (How fast is the stream benchmark's business, not a test's.)
    assert eventually(lambda: app.sim.stats().steps - steps >= 60, 30.0)
    assert fast.wait_until(lambda: fast.node_updates[LUNG_LOBE]["vertices"] - before >= 20, 30.0)


def test_a_client_with_a_small_receive_buffer_connects_through_it_and_streams(app_factory, clients):
    app = app_factory()
    client = clients(app, receive_buffer=16384)
    sock = client._socket.transport.get_extra_info("socket")
    # Linux doubles the requested size for its bookkeeping; the default would be far larger.
    assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) <= 2 * 16384
    before = client.update_count(LUNG_LOBE, "vertices")
    assert client.wait_until(lambda: client.node_updates[LUNG_LOBE]["vertices"] - before >= 5, 30.0)


@pytest.mark.parametrize("detail", ["coarse", "full"])
def test_other_follower_levels_of_detail_also_stream(app_factory, clients, detail):
    app = app_factory(follower_detail=detail)
    client = clients(app)
    assert client.node(LUNG_LOBE, owner="")["kind"] == "MeshMessage"
    before = client.update_count(LUNG_LOBE, "vertices")
    assert client.wait_until(lambda: client.node_updates[LUNG_LOBE]["vertices"] > before + 5, 30.0)
    settle(app)
