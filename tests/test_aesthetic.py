"""The aesthetic stage: score parsing, the voting rule on crafted score tables, labels that agree
with the stored cameras and parse back, the offline scorer, and end-to-end runs with the local
chat-completions server standing in for the model (online, with faults, and through batch files)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from puffin4m.cli import main
from puffin4m.engine import tables
from puffin4m.engine.config import (
    AestheticConfig,
    CaptionConfig,
    PipelineConfig,
    RenderConfig,
    RunConfig,
)
from puffin4m.engine.layout import GUIDANCE_COLUMNS, Layout
from puffin4m.engine.stage import AnswerSource, Inputs
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.pipeline import run_stage
from puffin4m.stages import aesthetic
from puffin4m.stages.aesthetic import OFFLINE_SCORER, preference_order, vote
from puffin4m.text import formats
from puffin4m.text.passes import CRITERIA, PASSES, judge, parse_score
from puffin4m.text.prompts import load_prompt
from puffin4m.vlm.requests import chat_body
from puffin4m.vlm.server import ChatServer, FaultPlan, completion_response, dry_run_answer

CONFIG = PipelineConfig(
    pipeline=RunConfig(chunk_digits=1),
    render=RenderConfig(
        width=64,
        height=48,
        min_views=1,
        max_views=1,
        cross_view_targets=0,
        photography_groups=2,
        photography_neighbours=4,
    ),
    caption=CaptionConfig(
        concurrency=8, max_attempts=2, timeout_s=5.0, backoff_s=0.01, max_backoff_s=0.05
    ),
)
OFFLINE = dataclasses.replace(CONFIG, aesthetic=AestheticConfig(offline=True))
MODEL = "dry-run"


def read(path) -> list[dict]:
    return tables.read_table(path).to_pylist()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """OUT/render of two synthetic rooms: two photography groups of five views each."""
    panoramas = tmp_path_factory.mktemp("panos")
    for seed in (1, 2):
        write_image(panoramas / f"room{seed}.jpg", synth.to_srgb8(synth.room(512, seed)))
    out = tmp_path_factory.mktemp("out")
    run_stage("ingest", out, CONFIG, inputs=Inputs(pano_dir=panoramas))
    run_stage("render", out, CONFIG)
    return out


def fresh_copy(rendered, tmp_path):
    """A copy of the rendered output to run the aesthetic stage in."""
    shutil.copytree(Layout(rendered).render_dir, Layout(tmp_path).render_dir)
    return tmp_path


# ---- answers ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "answer, score",
    [
        ("7", 7),
        (" 10\n", 10),
        ("Score: 8.", 8),
        ("6/10", 6),
        ("9 out of 10", 9),
        ("**3**", 3),
        ("", None),
        ("A fine photograph.", None),
        ("7.5", None),
        ("0", None),
        ("11", None),
        ("between 6 and 7", None),
        ("On a 1-10 scale: 7", None),
    ],
)
def test_an_answer_is_one_integer_from_1_to_10(answer, score):
    assert parse_score(answer) == score


def response(content: str) -> dict:
    return completion_response({"model": MODEL}, content)


def test_scoring_answers_without_a_score_are_rejected():
    vocabulary = load_vocabulary("paper")
    for criterion in CRITERIA:
        kept = judge(PASSES[criterion], response("Score: 8/10"), {}, vocabulary)
        assert (kept.text, kept.reason) == ("8", None)
        rejected = judge(PASSES[criterion], response("A balanced scene."), {}, vocabulary)
        assert rejected.text is None and "no single integer score" in rejected.reason
        assert rejected.raw == "A balanced scene."


def test_every_criterion_template_asks_for_a_score_the_dry_run_server_gives():
    for criterion in CRITERIA:
        prompt = load_prompt(PASSES[criterion].template)
        assert prompt.variables == frozenset()
        assert "single integer score from 1" in prompt.render() and "to 10" in prompt.render()
        body = chat_body(MODEL, prompt.render(), {}, "data:image/jpeg;base64,AAAA")
        assert parse_score(dry_run_answer(body)) is not None
        assert dry_run_answer(body) == dry_run_answer(body)


# ---- voting on crafted score tables ----------------------------------------------------------

# members 0..3; the turn of member 2 is the smallest, members 1 and 3 turn alike
MEMBERS = [
    {"member": 0, "pitch_offset": 0.0, "yaw_offset": 0.0},
    {"member": 1, "pitch_offset": 0.3, "yaw_offset": 0.0},
    {"member": 2, "pitch_offset": 0.0, "yaw_offset": -0.1},
    {"member": 3, "pitch_offset": 0.0, "yaw_offset": 0.3},
]
PREFERENCE = preference_order(MEMBERS)


def score_table(**scores: list) -> list[dict]:
    """Score rows from criterion=[score of member 0, 1, ...] (None: failed, 'pending')."""
    rows = []
    for criterion, values in scores.items():
        for member, value in enumerate(values):
            status = "failed" if value is None else "pending" if value == "pending" else "ok"
            rows.append(
                {
                    "criterion": criterion,
                    "member": member,
                    "status": status,
                    "score": value if status == "ok" else None,
                }
            )
    return rows


def test_ties_are_preferred_initial_first_then_by_smaller_turn_then_by_index():
    assert PREFERENCE == (0, 2, 1, 3)


def test_each_criterion_votes_for_its_top_view_and_most_votes_win():
    result = vote(
        score_table(
            viewpoint_creativity=[1, 9, 2, 3],
            subject_emphasis=[2, 8, 3, 1],
            compositional_balance=[5, 4, 9, 1],
            spatial_harmonisation=[3, 7, 2, 1],
        ),
        PREFERENCE,
    )
    assert (result.status, result.best_member) == ("ok", 1)
    assert result.votes == {0: 0, 1: 3, 2: 1, 3: 0}
    assert result.score_sums == {0: 11, 1: 28, 2: 16, 3: 6}
    assert result.voters == CRITERIA and result.abstentions == ()


def test_a_tied_top_score_votes_for_the_preferred_view():
    result = vote(
        score_table(
            viewpoint_creativity=[8, 8, 8, 8],
            subject_emphasis=[1, 7, 7, 1],
            compositional_balance=[1, 6, 1, 6],
            spatial_harmonisation=[9, 1, 1, 1],
        ),
        PREFERENCE,
    )
    assert result.votes == {0: 2, 1: 1, 2: 1, 3: 0}
    assert result.best_member == 0


def test_tied_votes_go_to_the_higher_sum_of_scores():
    result = vote(
        score_table(
            viewpoint_creativity=[9, 5, 1, 1],
            subject_emphasis=[9, 1, 1, 1],
            compositional_balance=[1, 9, 8, 8],
            spatial_harmonisation=[1, 9, 8, 8],
        ),
        PREFERENCE,
    )
    assert result.votes == {0: 2, 1: 2, 2: 0, 3: 0}
    assert result.score_sums[1] == 24 > result.score_sums[0] == 20
    assert result.best_member == 1


def test_tied_votes_and_sums_go_to_the_preferred_view():
    result = vote(
        score_table(
            viewpoint_creativity=[1, 9, 8, 1],
            subject_emphasis=[1, 8, 9, 1],
            compositional_balance=[1, 6, 5, 1],
            spatial_harmonisation=[1, 5, 6, 1],
        ),
        PREFERENCE,
    )
    assert result.votes[1] == result.votes[2] == 2
    assert result.score_sums[1] == result.score_sums[2] == 28
    assert result.best_member == 2  # the smaller turn


def test_a_criterion_with_a_missing_score_abstains():
    rows = score_table(
        viewpoint_creativity=[9, 1, 1, 1],
        subject_emphasis=[9, None, 1, 1],
        compositional_balance=[1, 9, 1, 1],
        spatial_harmonisation=[1, 9, 1, 1],
    )
    result = vote(rows, PREFERENCE)
    # subject emphasis would have voted for member 0 among the views it scored: it does not vote
    assert (result.status, result.best_member) == ("ok", 1)
    assert result.votes == {0: 1, 1: 2, 2: 0, 3: 0}
    assert result.voters == (
        "viewpoint_creativity",
        "compositional_balance",
        "spatial_harmonisation",
    )
    assert result.abstentions == ("subject_emphasis: no score for members [1]",)
    without_row = [r for r in rows if (r["criterion"], r["member"]) != ("subject_emphasis", 1)]
    assert vote(without_row, PREFERENCE) == result


def test_a_failed_criterion_and_too_few_voters_fail_the_group():
    rows = score_table(
        viewpoint_creativity=[None] * 4,
        subject_emphasis=[1, 2, None, 4],
        compositional_balance=[1, 9, 1, 1],
        spatial_harmonisation=[1, 1, 1, 9],
    )
    result = vote(rows, PREFERENCE)
    assert (result.status, result.best_member) == ("failed", None)
    assert result.reason.startswith("only 2 of 4 criteria scored every view (at least 3 must)")
    assert "viewpoint_creativity: no score for members [0, 1, 2, 3]" in result.reason
    assert "subject_emphasis: no score for members [2]" in result.reason
    relaxed = vote(rows, PREFERENCE, min_criteria=2)
    assert (relaxed.status, relaxed.best_member) == ("ok", 1)  # 1 vote each: sums 10 = 10, 1 first


def test_a_group_waits_for_pending_scores():
    result = vote(
        score_table(
            viewpoint_creativity=[1, "pending", 1, 1],
            subject_emphasis=[1, 2, 3, 4],
            compositional_balance=[1, 9, 1, 1],
            spatial_harmonisation=[1, 1, 1, 9],
        ),
        PREFERENCE,
    )
    assert (result.status, result.reason, result.best_member) == (
        "pending",
        "1 scores not answered yet",
        None,
    )


# ---- labels ----------------------------------------------------------------------------------


def camera_row(member: int, pitch: float, yaw: float) -> dict:
    return {
        "view_id": f"p_g0_{member:02d}",
        "group_id": "p_g0",
        "pano_id": "p",
        "member": member,
        "file": f"views/p_g0_{member:02d}.jpg",
        "roll": 0.0,
        "pitch": pitch,
        "yaw": yaw,
        "vfov": 1.2,
        "width": 64,
        "height": 48,
        "pitch_offset": pitch - 0.1,
        "yaw_offset": formats.yaw_offset(6.2, yaw),
    }


GROUP = [camera_row(0, 0.1, 6.2), camera_row(1, -0.2, 0.15), camera_row(2, 0.3, 5.9)]


def test_the_label_turns_to_the_best_view_across_the_seam_and_parses_back():
    scores = score_table(
        viewpoint_creativity=[1, 9, 1],
        subject_emphasis=[1, 9, 1],
        compositional_balance=[1, 9, 1],
        spatial_harmonisation=[9, 1, 1],
    )
    label = aesthetic.group_label(GROUP, scores, "some-vlm")
    assert (label["status"], label["best_member"], label["initial_is_best"]) == ("ok", 1, False)
    assert label["pitch_offset"] == GROUP[1]["pitch"] - GROUP[0]["pitch"]
    assert label["yaw_offset"] == pytest.approx(0.15 + 2 * math.pi - 6.2)  # turns right
    assert label["yaw_offset"] == GROUP[1]["yaw_offset"]
    camera, yaw_change, pitch_change = formats.parse_guidance_answer(label["answer"])
    assert camera == (0.0, 0.1, 1.2)
    assert (yaw_change, pitch_change) == (
        round(label["yaw_offset"], 4),
        round(label["pitch_offset"], 4),
    )
    assert label["votes"] == [1, 3, 0] and label["scorer"] == "some-vlm"
    assert label["prompt"] == load_prompt("photographic_guidance").render()
    assert label["template_hash"] == load_prompt("photographic_guidance").hash


def test_when_the_initial_view_wins_the_label_says_so_with_zero_offsets():
    scores = score_table(**{criterion: [5, 5, 5] for criterion in CRITERIA})
    label = aesthetic.group_label(GROUP, scores, OFFLINE_SCORER)
    assert (label["best_member"], label["initial_is_best"]) == (0, True)
    assert (label["pitch_offset"], label["yaw_offset"]) == (0.0, 0.0)
    assert label["answer"].endswith("are: 0.0000, 0.0000.")


def test_a_failed_group_has_no_label_but_says_why():
    scores = score_table(**{criterion: [5, None, 5] for criterion in CRITERIA})
    label = aesthetic.group_label(GROUP, scores, "some-vlm")
    assert label["status"] == "failed" and "only 0 of 4 criteria" in label["reason"]
    assert label["best_member"] is None and label["answer"] is None
    assert label["file"] == GROUP[0]["file"] and label["pitch"] == 0.1


# ---- the offline scorer ----------------------------------------------------------------------


def test_the_offline_statistics_follow_their_descriptions():
    level = {"roll": 0.0, "pitch": 0.0}
    flat = np.full((48, 64, 3), 128, np.uint8)
    centred, aside = flat.copy(), flat.copy()
    centred[18:30, 26:38] = 255
    aside[:12, :12] = 255
    ramp = np.broadcast_to(np.linspace(0, 255, 64, dtype=np.uint8)[None, :, None], (48, 64, 3))
    stats = {
        name: aesthetic.offline_statistics(image, level)
        for name, image in (("flat", flat), ("centred", centred), ("aside", aside), ("ramp", ramp))
    }
    assert stats["ramp"]["viewpoint_creativity"] > stats["flat"]["viewpoint_creativity"] == 0.0
    assert stats["centred"]["subject_emphasis"] > 1.5 > stats["aside"]["subject_emphasis"]
    assert stats["centred"]["compositional_balance"] == pytest.approx(1.0)
    assert stats["aside"]["compositional_balance"] < 0.1
    tilted = aesthetic.offline_statistics(flat, {"roll": 0.0, "pitch": -math.pi / 8})
    assert tilted["spatial_harmonisation"] == pytest.approx(0.5)
    assert stats["flat"]["spatial_harmonisation"] == 1.0
    assert [aesthetic.offline_score("spatial_harmonisation", s) for s in (-1, 0, 0.5, 1, 2)] == [
        1,
        1,
        6,
        10,
        10,
    ]


def test_without_a_model_nothing_is_labelled_unless_the_offline_scorer_is_asked_for(
    rendered, tmp_path
):
    out = fresh_copy(rendered, tmp_path)
    assert run_stage("aesthetic", out, CONFIG) == {"skipped": aesthetic.NO_MODEL}
    assert not Layout(out).aesthetic_labels.exists()
    assert "image statistics, not aesthetics" in aesthetic.NO_MODEL


def test_the_offline_scorer_is_deterministic_and_named_in_every_label(rendered, tmp_path):
    out = fresh_copy(rendered, tmp_path)
    first = run_stage("aesthetic", out, OFFLINE)
    scores, labels = read(Layout(out).aesthetic_scores), read(Layout(out).aesthetic_labels)
    assert first["groups"] == {"ok": 4} and first["scores"] == {"ok": 4 * 5 * len(CRITERIA)}
    assert {row["scorer"] for row in scores + labels} == {OFFLINE_SCORER}
    assert all(row["via"] == "offline" and 1 <= row["score"] <= 10 for row in scores)
    run_stage("aesthetic", out, OFFLINE)
    assert read(Layout(out).aesthetic_scores) == scores
    assert read(Layout(out).aesthetic_labels) == labels


# ---- end to end with the local server --------------------------------------------------------


def check_labels(out, scorer: str) -> list[dict]:
    """Every ok label against the stored cameras and its own answer; returns the labels."""
    views = {row["view_id"]: row for row in read(Layout(out).render_table("photography"))}
    groups = {row["group_id"] for row in views.values()}
    labels = read(Layout(out).aesthetic_labels)
    assert sorted(label["group_id"] for label in labels) == sorted(groups)
    for label in labels:
        assert label["scorer"] == scorer
        if label["status"] != "ok":
            assert label["reason"]
            continue
        initial, best = views[f"{label['group_id']}_00"], views[label["best_view_id"]]
        assert label["pitch_offset"] == best["pitch"] - initial["pitch"] == best["pitch_offset"]
        assert label["yaw_offset"] == formats.yaw_offset(initial["yaw"], best["yaw"])
        assert label["yaw_offset"] == best["yaw_offset"]
        assert label["initial_is_best"] == (best["member"] == 0)
        camera, yaw_change, pitch_change = formats.parse_guidance_answer(label["answer"])
        assert camera == tuple(round(initial[k], 4) for k in ("roll", "pitch", "vfov"))
        assert (yaw_change, pitch_change) == (
            round(label["yaw_offset"], 4),
            round(label["pitch_offset"], 4),
        )
    return labels


def test_online_scores_label_every_group_and_a_rerun_asks_nothing(rendered, tmp_path):
    out = fresh_copy(rendered, tmp_path)
    with ChatServer() as server:
        answers = AnswerSource(models={"aesthetic": MODEL}, endpoint=server.url)
        first = run_stage("aesthetic", out, CONFIG, answers=answers)
        second = run_stage("aesthetic", out, CONFIG, answers=answers)
    views = 4 * 5
    assert first["requests_sent"] == views * len(CRITERIA) and second["requests_sent"] == 0
    assert first["groups"] == second["groups"] == {"ok": 4}
    labels = check_labels(out, MODEL)
    scores = read(Layout(out).aesthetic_scores)
    assert all(
        row["via"] == "online"
        and row["template"] == f"aesthetic_{row['criterion']}"
        and row["raw_answer"] == str(row["score"])
        for row in scores
    )
    rows = Layout(out).guidance_rows()
    assert [row["group_id"] for row in rows] == [label["group_id"] for label in labels]
    assert set(rows[0]) == set(GUIDANCE_COLUMNS)
    assert all(
        row["file"].endswith("_00.jpg") and row["template"] == "photographic_guidance"
        for row in rows
    )


def test_answers_without_a_score_are_retried_then_their_criterion_abstains(rendered, tmp_path):
    out = fresh_copy(rendered, tmp_path)
    plan = FaultPlan(scenarios=((None,), (None,), ("no_score", None), ("no_score",)))
    with ChatServer(faults=plan) as server:
        run_stage(
            "aesthetic",
            out,
            CONFIG,
            answers=AnswerSource(models={"aesthetic": MODEL}, endpoint=server.url),
        )
        scenario = {
            row["request_key"]: plan.scenario_of(row["request_key"])
            for row in read(Layout(out).aesthetic_scores)
        }
    scores = read(Layout(out).aesthetic_scores)
    for row in scores:
        if scenario[row["request_key"]] == ("no_score",):
            assert row["status"] == "failed" and "no single integer score" in row["reason"]
            assert row["attempts"] == 2 and row["raw_answer"] == "A carefully framed photograph."
        else:
            assert row["status"] == "ok"
            assert row["attempts"] == (2 if scenario[row["request_key"]][0] else 1)
    assert {row["status"] for row in scores} == {"ok", "failed"}
    for label in check_labels(out, MODEL):
        mine = [row for row in scores if row["group_id"] == label["group_id"]]
        complete = [
            c
            for c in CRITERIA
            if all(row["status"] == "ok" for row in mine if row["criterion"] == c)
        ]
        assert label["voting_criteria"] == complete
        assert label["status"] == ("ok" if len(complete) >= 3 else "failed")


def test_batch_export_then_import_gives_the_online_labels(rendered, tmp_path):
    online = fresh_copy(rendered, tmp_path / "online")
    with ChatServer() as server:
        run_stage(
            "aesthetic",
            online,
            CONFIG,
            answers=AnswerSource(models={"aesthetic": MODEL}, endpoint=server.url),
        )
    out = fresh_copy(rendered, tmp_path / "batch")
    requests = tmp_path / "requests.jsonl"
    exported = run_stage(
        "aesthetic",
        out,
        CONFIG,
        answers=AnswerSource(models={"aesthetic": MODEL}, export_batch=requests),
    )
    assert exported["exported"] == 4 * 5 * len(CRITERIA) and exported["groups"] == {"pending": 4}
    assert Layout(out).guidance_rows() == []
    results = tmp_path / "results.jsonl"
    with requests.open() as lines, results.open("w") as answers:
        for line in map(json.loads, lines):
            body = completion_response(line["body"], dry_run_answer(line["body"]))
            answers.write(
                json.dumps(
                    {"custom_id": line["custom_id"], "response": {"status_code": 200, "body": body}}
                )
                + "\n"
            )
    imported = run_stage(
        "aesthetic",
        out,
        CONFIG,
        answers=AnswerSource(models={"aesthetic": MODEL}, import_batch=results),
    )
    assert imported["import"]["unknown_ids"] == 0 and imported["groups"] == {"ok": 4}
    assert Layout(out).guidance_rows() == Layout(online).guidance_rows()
    assert {row["via"] for row in read(Layout(out).aesthetic_scores)} == {"batch"}


def test_the_command_line(rendered, tmp_path):
    out = fresh_copy(rendered, tmp_path)
    runner = CliRunner()
    refused = runner.invoke(main, ["aesthetic", str(out)])
    assert refused.exit_code == 2 and "--offline" in refused.output
    both = runner.invoke(main, ["aesthetic", str(out), "--offline", "--endpoint", "http://x"])
    assert both.exit_code == 2
    nameless = runner.invoke(main, ["aesthetic", str(out), "--endpoint", "http://x"])
    assert nameless.exit_code == 2 and "--model" in nameless.output
    offline = runner.invoke(main, ["aesthetic", str(out), "--offline"])
    assert offline.exit_code == 0, offline.output
    assert json.loads(offline.output[offline.output.index("{") :])["scorer"] == OFFLINE_SCORER
    with ChatServer() as server:
        online = runner.invoke(
            main, ["aesthetic", str(out), "--endpoint", server.url, "--model", MODEL]
        )
    assert online.exit_code == 0, online.output
    check_labels(out, MODEL)


def test_end_to_end_on_the_shared_panoramas(shared_panoramas, tmp_path):
    picked = tmp_path / "panos"
    picked.mkdir()
    for name in ("lgtnet_demo_bathroom_indoor.png", "aframe_lake_outdoor.jpg"):
        if (shared_panoramas / name).is_file():
            shutil.copy(shared_panoramas / name, picked / name)
    config = dataclasses.replace(
        CONFIG,
        render=dataclasses.replace(
            CONFIG.render, width=256, height=256, photography_groups=1, photography_neighbours=8
        ),
    )
    out = tmp_path / "out"
    run_stage("ingest", out, config, inputs=Inputs(pano_dir=picked))
    run_stage("render", out, config)
    groups = len({row["group_id"] for row in read(Layout(out).render_table("photography"))})
    assert groups >= 1
    with ChatServer() as server:
        summary = run_stage(
            "aesthetic",
            out,
            config,
            answers=AnswerSource(models={"aesthetic": MODEL}, endpoint=server.url),
        )
    assert summary["groups"] == {"ok": groups}
    check_labels(out, MODEL)
    assert len(Layout(out).guidance_rows()) == groups
    offline = dataclasses.replace(config, aesthetic=AestheticConfig(offline=True))
    assert run_stage("aesthetic", out, offline)["groups"] == {"ok": groups}
    check_labels(out, OFFLINE_SCORER)
