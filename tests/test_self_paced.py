"""Self-paced mode: every browser runs its own copy of a lesson, in its own scene, up to a cap."""

from __future__ import annotations

import functools
import time

import numpy as np
import pytest

from server.breath_table import BreathKey, BreathTable, BreathTables, render_entries, table_volumes
from server.lesson_text import MIN_REVIEW_S
from server.sim_loop import SimLoop
from tests.lesson_support import QUIZ_MOVES_ON, markdown_with, press, saved_lesson, setup_for
from tests.server_support import eventually, settle
from tests.thorax_double import build_thorax_double

LUNG = "/thorax/lungs/left"
LOBE = "/thorax/lungs/left/upper"


@pytest.fixture
def self_paced(app_factory, clients, tmp_path):
    def start(**options):
        options.setdefault("max_students", 4)
        app = app_factory(lessons=setup_for(tmp_path, self_paced=True, **options), stylus=False)
        return app

    return start


def own_node(client, app, name: str):
    """``client``'s own copy of node ``name`` (its student tier, in its ``client.scene``). A wire
    client cannot see its id; sessions are numbered in connection order (``connect`` notes it)."""
    return client.node(name, owner=str(sorted(app.sessions)[client.connection_index]))


def connect(clients, app, index: int):
    client = clients(app)
    client.connection_index = index
    assert client.wait_until(lambda: bool(markdown_with(client, "step 1 of 5")), 30.0)
    return client


def test_two_students_are_on_different_steps_with_their_own_scenes_and_cameras(self_paced, clients):
    app = self_paced()
    first, second = connect(clients, app, 0), connect(clients, app, 1)
    assert not app.presenters()  # nobody leads a self-paced class
    press(first, "Next step ▶")
    press(first, "Next step ▶")
    assert first.wait_until(lambda: bool(markdown_with(first, "step 3 of 5")), 30.0)
    settle(app)
    students = [app.lessons.students[i] for i in sorted(app.lessons.students)]
    assert [s.index for s in students] == [2, 0]
    # Step 3 shows the lungs, step 1 hides them: each browser's own nodes say so.
    assert first.wait_until(
        lambda: (n := own_node(first, app, LUNG)) is not None and n["visible"] is True, 30.0
    )
    assert second.wait_until(
        lambda: (n := own_node(second, app, LUNG)) is not None and n["visible"] is False, 30.0
    )
    assert markdown_with(second, "step 1 of 5") and not markdown_with(second, "step 3 of 5")
    # The first student looks from the subject's right, the second still from the front.
    centre = app.centre

    def camera_x(client):
        positions = [m["position"] for m in client.camera_messages if m["type"] == "SetCameraPositionMessage"]
        return positions[-1][0] - centre[0] if positions else 0.0

    assert first.wait_until(lambda: camera_x(first) > 0.3, 30.0)
    assert abs(camera_x(second)) < 0.05
    # Each student breathes on their own frames (the shared simulation is paused: it only renders
    # breath tables), so the lobes' bones keep moving in both browsers.
    assert app.sim.paused
    assert eventually(lambda: all(s.seq > 10 for s in students), 30.0)
    for client in (first, second):
        assert client.wait_until(lambda c=client: c.update_count(LOBE, "bones") > 20, 30.0)


def test_past_the_cap_a_browser_is_told_the_class_is_full_and_let_in_when_a_seat_frees(self_paced, clients):
    app = self_paced(max_students=1)
    first = connect(clients, app, 0)
    waiting = clients(app)
    assert waiting.wait_until(lambda: bool(markdown_with(waiting, "This self-paced class is full")), 30.0)
    (message,) = markdown_with(waiting, "This self-paced class is full")
    assert "--max-students 1" in message
    assert not markdown_with(waiting, "step 1 of 5") and len(app.lessons.students) == 1
    first.close()
    assert waiting.wait_until(lambda: bool(markdown_with(waiting, "step 1 of 5")), 30.0)
    assert not markdown_with(waiting, "This self-paced class is full")


def test_a_named_students_step_and_score_survive_a_restart(self_paced, clients):
    app = self_paced()
    student = connect(clients, app, 0)
    student.set_value(student.wait_gui("Your name").uuid, "Zoë")
    press(student, "Keep my progress")
    assert student.wait_until(lambda: bool(markdown_with(student, "Progress kept as **Zoë**")), 30.0)
    press(student, "Next step ▶")
    press(student, "B")
    assert student.wait_until(lambda: bool(markdown_with(student, "**Correct.**")), 30.0)
    press(student, "Next step ▶")
    assert student.wait_until(lambda: bool(markdown_with(student, "step 3 of 5")), 30.0)
    app.stop()

    again = self_paced()
    back = connect(clients, again, 0)
    back.set_value(back.wait_gui("Your name").uuid, "zoë")
    press(back, "Keep my progress")
    assert back.wait_until(lambda: bool(markdown_with(back, "step 3 of 5")), 30.0)
    assert back.wait_until(lambda: bool(markdown_with(back, "**Score:** 1 of 1")), 30.0)


def test_a_students_quiz_step_moves_on_by_itself_after_their_answer(self_paced, clients, tmp_path):
    app = self_paced(lesson=saved_lesson(tmp_path, QUIZ_MOVES_ON, "moves_on"))
    first, second = clients(app), clients(app)
    for client in (first, second):
        assert client.wait_until(lambda c=client: bool(markdown_with(c, "step 1 of 2")), 30.0)
    before_answer = time.monotonic()
    press(first, "A")
    assert first.wait_until(lambda: bool(markdown_with(first, "**Correct.**")), 30.0)
    settle(app)
    students = [app.lessons.students[i] for i in sorted(app.lessons.students)]
    assert students[0].advance_at >= before_answer + MIN_REVIEW_S
    assert students[1].advance_at is None
    assert first.wait_until(lambda: bool(markdown_with(first, "step 2 of 2")), 30.0)
    settle(app)
    # The other student, who has not answered, is still on the question.
    assert [s.index for s in students] == [1, 0]


def test_a_students_actions_are_their_own(self_paced, clients):
    app = self_paced()
    first, second = connect(clients, app, 0), connect(clients, app, 1)
    # The second browser forges a click on the first one's Next button: refused, nothing moves.
    second.click(first.wait_gui("Next step ▶").uuid)
    assert eventually(lambda: app.guard.refused["GuiUpdateMessage"] >= 1, 30.0)
    settle(app)
    assert [app.lessons.students[i].index for i in sorted(app.lessons.students)] == [0, 0]


# --- breath tables, on the thorax double ----------------------------------------------------------


@pytest.fixture(scope="module")
def thorax():
    return build_thorax_double()


def test_a_table_spans_the_patterns_volumes_and_a_held_breath_is_one_entry():
    quiet = BreathKey("quiet", (), 1.0)
    volumes = table_volumes(quiet)
    low, high = quiet.make_pattern().volume_range_ml
    assert volumes[0] == pytest.approx(low) and volumes[-1] == pytest.approx(high)
    assert np.all(np.diff(volumes) <= 50.0 + 1e-9)
    held = BreathKey("quiet", (), 1.0, held=0.5)
    assert table_volumes(held) == pytest.approx((0.5 * quiet.make_pattern().volumes.ic_ml,))
    assert len(table_volumes(BreathKey("apnoea", (), 1.0))) == 1


def test_a_table_frame_is_the_thorax_held_at_the_patterns_volume(thorax):
    key = BreathKey("deep", (), 2.0)
    volumes = table_volumes(key)
    table = BreathTable(key, volumes, render_entries(thorax, key, volumes))
    assert thorax.pattern.name == "quiet" and thorax.exaggeration == 1.0  # left as it was
    pattern = key.make_pattern()
    # At an entry's own volume the frame is that entry; between entries, close to the held shape.
    for t in (0.0, 1.3, 4.1, 7.7):
        frame = table.frame_at(t, 1, paused=False, speed=1.0)
        thorax.set_pattern("deep")
        thorax.exaggeration = 2.0
        thorax.set_inspiration(pattern.volume_above_frc_ml(t) / pattern.volumes.ic_ml)
        for organ_id in ("lung_L", "diaphragm"):
            assert np.abs(frame.deformed[organ_id] - thorax.display_positions(organ_id)).max() < 2e-3
        index = thorax.rigid_ids.index("rib_L06")
        wxyz, position = thorax.display_pose("rib_L06")
        assert abs(abs(float(np.dot(frame.rigid_wxyz[index], wxyz))) - 1.0) < 1e-4
        assert np.abs(frame.rigid_position[index] - position).max() < 1e-3
        assert frame.readouts["flow_ml_s"] == pytest.approx(pattern.flow_ml_s(t))
        assert frame.readouts["phase"] == pattern.phase(t)
        assert frame.exaggeration == 2.0 and not frame.holding
    thorax.set_pattern("quiet")
    thorax.exaggeration = 1.0


def test_tables_are_rendered_once_through_the_simulation_and_kept_within_budget(thorax):
    loop = SimLoop(build_thorax_double())
    ready, failed = [], []
    tables = BreathTables(
        loop, on_ready=ready.append, on_failed=lambda k, m: failed.append(m), budget_bytes=1
    )
    tables.start()
    try:
        quiet, deep = BreathKey("quiet", (), 1.0), BreathKey("deep", (), 1.0)
        assert tables.request(quiet) is None
        assert tables.request(quiet) is None  # asked twice, rendered once
        assert eventually(lambda: ready == [quiet], 30.0)
        assert tables.request(quiet) is not None
        tables.request(deep)
        assert eventually(lambda: ready == [quiet, deep], 30.0)
        # A one-byte budget keeps only the newest table (one is always kept).
        assert tables.get(quiet) is None and tables.get(deep) is not None and len(tables) == 1
        tables.request(BreathKey("quiet", (("rate_bpm", 99.0),), 1.0))
        assert eventually(lambda: len(failed) == 1, 30.0) and "rate_bpm" in failed[0]
        assert tables.rendered == 2
    finally:
        tables.stop()


def test_a_table_renders_in_the_simulations_own_process():
    from server.sim_process import SimProcess

    simulation = SimProcess(build_thorax_double, {}).prepare()
    try:
        key = BreathKey("quiet", (), 1.0)
        volumes = table_volumes(key)[:3]
        entries = simulation.apply(functools.partial(render_entries, key=key, volumes_ml=volumes))
        assert len(entries) == 3 and set(entries[0].deformed) == set(simulation.deformable_ids)
        assert not np.allclose(entries[0].deformed["lung_L"], entries[-1].deformed["lung_L"])
    finally:
        simulation.stop()


def test_browsers_that_come_and_go_leave_no_lesson_state_behind(self_paced, clients):
    app = self_paced(max_students=1)
    staying = connect(clients, app, 0)
    for _ in range(8):
        visitor = clients(app)  # past the cap: it waits
        assert visitor.wait_until(lambda v=visitor: bool(markdown_with(v, "class is full")), 30.0)
        visitor.close()
    assert eventually(lambda: len(app.sessions) == 1, 30.0)
    settle(app)
    runtime = app.lessons
    assert list(runtime.students) == list(app.sessions) and runtime.waiting == []
    assert set(runtime._role_lines) == set(app.sessions) and runtime._full_notes == {}
    assert markdown_with(staying, "step 1 of 5")
