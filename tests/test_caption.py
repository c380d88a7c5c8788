"""The caption stage against a real chat-completions server on 127.0.0.1 that injects faults
(puffin4m.vlm.server): online with retries, resumed after SIGKILL, and through batch files."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from puffin4m.engine import tables
from puffin4m.engine.config import CaptionConfig, PipelineConfig
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import AnswerSource
from puffin4m.geometry.terms import photographic_terms
from puffin4m.imaging.panorama_io import encode_jpeg
from puffin4m.pipeline import run_stage
from puffin4m.vlm.cache import ResponseCache
from puffin4m.vlm.client import EndpointError, RetryPolicy, retry_after_seconds
from puffin4m.vlm.requests import canonical_json, chat_body, chat_data, image_data_url, request_key
from puffin4m.vlm.server import ChatServer, FaultPlan, completion_response, dry_run_answer

MODELS = {"caption": "vl-7b", "distill": "text-7b", "reasoning": "vl-32b"}
FAST = CaptionConfig(
    concurrency=8, max_attempts=4, timeout_s=0.5, backoff_s=0.01, max_backoff_s=2.0
)
SCENARIOS = (
    (None,),
    ("rate_limit", None),
    ("server_error", "unavailable", None),
    ("slow", None),
    ("drop", None),
    ("malformed_json", None),
    ("empty_choices", None),
    ("refusal", "truncated", None),
    ("empty_answer", None),
    ("missing_term", None),
    ("server_error",),  # never answers: failed, not recorded, tried again by the next run
    ("refusal",),  # always refuses: failed and recorded with the refusal
)


def make_views(out: Path, count: int, seed: int = 0) -> list[dict]:
    """OUT/render with `count` small crops and their labels."""
    rng = np.random.default_rng(seed)
    rows = []
    for index in range(count):
        roll, pitch = np.radians(rng.uniform(-45, 45, 2))
        vfov, yaw = np.radians(rng.uniform(20, 105)), np.radians(rng.uniform(0, 360))
        terms = photographic_terms(roll, pitch, vfov)
        view_id = f"pano{seed:04d}_{index:03d}"
        file = f"views/{view_id}.jpg"
        path = out / "render" / file
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(encode_jpeg(rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)))
        rows.append(
            {
                "view_id": view_id,
                "pano_id": f"pano{seed:04d}",
                "view_index": index,
                "file": file,
                "roll": roll,
                "pitch": pitch,
                "yaw": yaw,
                "vfov": vfov,
                "width": 16,
                "height": 16,
                "focal": 8 / math.tan(vfov / 2),
                "roll_term": terms["roll"],
                "pitch_term": terms["pitch"],
                "vfov_term": terms["vfov"],
                "vocabulary": "paper",
                "upsampling_factor": 1.0,
                "invalid_fraction": 0.0,
                "pano_width": 64,
                "pano_height": 32,
            }
        )
    tables.write_table(out / "render" / "labels.parquet", rows, tables.LABELS)
    return rows


def config(**caption_settings) -> PipelineConfig:
    return PipelineConfig(caption=dataclasses.replace(FAST, **caption_settings))


def captions_table(out: Path) -> list[dict]:
    return pq.read_table(Layout(out).captions_table).to_pylist()


def test_every_view_is_captioned_exactly_once_or_failed_with_a_reason(tmp_path):
    make_views(tmp_path, 24)
    plan = FaultPlan(scenarios=SCENARIOS)
    with ChatServer(faults=plan, slow_s=1.5) as server:
        stats = run_stage(
            "caption", tmp_path, config(), answers=AnswerSource(models=MODELS, endpoint=server.url)
        )
        rows = captions_table(tmp_path)
        assert len(rows) == 24 * 3 and {r["pass"] for r in rows} == set(MODELS)
        met = {plan.scenario_of(r["request_key"]) for r in rows if r["request_key"]}
        assert met == set(SCENARIOS)  # every fault was met
        for row in rows:
            if row["request_key"] is None:  # its caption failed: pending or failed as that is
                assert row["pass"] == "distill" and "needs the caption pass" in row["reason"]
                continue
            served = server.requests_for(row["request_key"])
            scenario = plan.scenario_of(row["request_key"])
            if row["pass"] != "reasoning":  # only reasoning answers have terms to leave out
                scenario = tuple(f for f in scenario if f != "missing_term") or (None,)
            if scenario[-1] is None:  # answers within the cap
                assert row["status"] == "ok" and row["text"] and row["reason"] is None
                assert [s.fault for s in served].count(None) == 1, row
                assert served[-1].fault is None  # nothing asked after the success
                assert row["attempts"] == len(served) == len(scenario)
            else:
                assert row["status"] == "failed" and "gave up after 4 attempts" in row["reason"]
                assert len(served) == 4 and row["attempts"] == 4
                assert row["raw_answer"] == (
                    None
                    if scenario == ("server_error",)
                    else "I'm sorry, but I can't help with that request."
                )
            if scenario[0] == "rate_limit":
                assert served[1].time - served[0].time >= 1.0  # Retry-After: 1 honoured
        assert stats["passes"]["caption"]["ok"] + stats["passes"]["caption"]["failed"] == 24
        # a rerun asks again only what met nothing but errors
        before = len(server.log)
        again = run_stage(
            "caption", tmp_path, config(), answers=AnswerSource(models=MODELS, endpoint=server.url)
        )
        asked = {s.key for s in server.log[before:]}
        assert asked and all(plan.scenario_of(k) == ("server_error",) for k in asked)
        assert again["passes"]["reasoning"]["ok"] == stats["passes"]["reasoning"]["ok"]


def test_identical_requests_share_one_answer(tmp_path):
    rows = make_views(tmp_path, 4)
    first = tmp_path / "render" / rows[0]["file"]
    for row in rows[1:]:  # same crop, same terms: the same request
        (tmp_path / "render" / row["file"]).write_bytes(first.read_bytes())
    labels = [dict(rows[0], view_id=r["view_id"], file=r["file"]) for r in rows]
    tables.write_table(tmp_path / "render" / "labels.parquet", labels, tables.LABELS)
    with ChatServer() as server:
        run_stage(
            "caption",
            tmp_path,
            config(passes=("caption",)),
            answers=AnswerSource(models=MODELS, endpoint=server.url),
        )
        assert len(server.log) == 1
    assert {r["text"] for r in captions_table(tmp_path)} == {captions_table(tmp_path)[0]["text"]}


RUN_STAGE = """
import sys
from puffin4m.engine.config import CaptionConfig, PipelineConfig
from puffin4m.engine.stage import AnswerSource
from puffin4m.pipeline import run_stage
config = PipelineConfig(caption=CaptionConfig(concurrency=3))
models = dict.fromkeys(("caption", "distill", "reasoning"), "m")
run_stage("caption", sys.argv[1], config, answers=AnswerSource(models=models, endpoint=sys.argv[2]))
"""


def test_a_killed_run_resumes_without_asking_again(tmp_path):
    make_views(tmp_path, 30)
    with ChatServer(latency_s=0.05) as server:
        command = [sys.executable, "-c", RUN_STAGE, str(tmp_path), server.url]
        first = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        cache_file = Layout(tmp_path).caption_cache
        deadline = time.time() + 30
        while time.time() < deadline and (
            not cache_file.exists() or cache_file.read_text().count("\n") < 25
        ):
            time.sleep(0.02)
        os.kill(first.pid, signal.SIGKILL)
        first.wait()
        with ResponseCache(cache_file) as cache:
            answered = {k for k, r in cache.records.items() if r["status"] == "ok"}
        assert 25 <= len(answered) < 90 and not Layout(tmp_path).captions_table.exists()
        restart = time.time()
        subprocess.run(command, check=True, capture_output=True)
        asked_again = {s.key for s in server.log if s.time >= restart}
        assert asked_again and not asked_again & answered
        rows = captions_table(tmp_path)
        assert len(rows) == 90 and {r["status"] for r in rows} == {"ok"}
        counts = {key: len(server.requests_for(key)) for key in answered}
        assert set(counts.values()) == {1}


def answer_batch(requests: Path, results: Path, tweak=lambda index, line: line) -> None:
    """Answer a batch input file as a batch service would (dry-run answers)."""
    lines = []
    for index, text in enumerate(requests.read_text().splitlines()):
        request = json.loads(text)
        assert request["method"] == "POST" and request["url"] == "/v1/chat/completions"
        body = request["body"]
        line = {
            "id": f"batch_req_{index}",
            "custom_id": request["custom_id"],
            "response": {
                "status_code": 200,
                "request_id": str(index),
                "body": completion_response(body, dry_run_answer(body)),
            },
            "error": None,
        }
        lines.append(tweak(index, line))
    results.write_text("".join(t if isinstance(t, str) else json.dumps(t) + "\n" for t in lines))


def failing(index: int, line: dict):
    """Lines 0-2 fail in three ways; line 3 is not JSON; the last is for an unknown request."""
    if index == 0:
        return {**line, "response": None, "error": {"code": "batch_expired", "message": "late"}}
    if index == 1:
        return {**line, "response": {"status_code": 500, "body": {"error": "boom"}}}
    if index == 2:
        line["response"]["body"]["choices"][0]["message"]["content"] = "I cannot help with that."
    if index == 3:
        return "{not json\n"
    if index == 5:
        return {**line, "custom_id": "caption:nope_000:0123456789abcdef01234567"}
    return line


def test_batch_round_trip_with_failed_and_unknown_lines(tmp_path):
    make_views(tmp_path, 6)
    requests, results = tmp_path / "requests.jsonl", tmp_path / "results.jsonl"
    run = dict(export_batch=requests)
    both, first = config(passes=("caption", "distill")), config(passes=("caption",))
    exported = run_stage("caption", tmp_path, both, answers=AnswerSource(models=MODELS, **run))
    assert exported["exported"] == 6  # distill waits for the captions
    assert exported["passes"]["distill"]["pending"] == 6
    answer_batch(requests, results, failing)
    report = run_stage(
        "caption", tmp_path, both, answers=AnswerSource(models=MODELS, import_batch=results)
    )
    assert report["import"]["malformed_lines"] == [4]
    assert report["import"]["unknown_ids"] == 1
    rows = {(r["view_id"], r["pass"]): r for r in captions_table(tmp_path)}
    custom_ids = [json.loads(t)["custom_id"] for t in requests.read_text().splitlines()]
    views = [c.split(":")[1] for c in custom_ids]
    assert "batch_expired" in rows[views[0], "caption"]["reason"]
    assert "HTTP 500 in batch" in rows[views[1], "caption"]["reason"]
    assert "refusal" in rows[views[2], "caption"]["reason"]
    assert rows[views[3], "caption"]["status"] == "pending"  # its line was not JSON
    assert rows[views[5], "caption"]["status"] == "pending"  # its line named another id
    assert (
        rows[views[4], "caption"]["status"] == "ok" and rows[views[4], "caption"]["via"] == "batch"
    )
    # the second export: the distillation of the one caption that is ok, the two captions
    # that were never answered; failed ones only when asked to retry them
    run_stage("caption", tmp_path, both, answers=AnswerSource(models=MODELS, export_batch=requests))
    assert sorted(
        json.loads(t)["custom_id"].split(":")[0] + ":" + json.loads(t)["custom_id"].split(":")[1]
        for t in requests.read_text().splitlines()
    ) == sorted([f"caption:{views[3]}", f"caption:{views[5]}", f"distill:{views[4]}"])
    run_stage(
        "caption",
        tmp_path,
        first,
        answers=AnswerSource(models=MODELS, export_batch=requests),
        retry_failed=True,
    )
    assert len(requests.read_text().splitlines()) == 5
    answer_batch(requests, results)
    run_stage("caption", tmp_path, first, answers=AnswerSource(models=MODELS, import_batch=results))
    again = run_stage(
        "caption", tmp_path, first, answers=AnswerSource(models=MODELS, import_batch=results)
    )
    assert again["import"]["already_settled"] == 5
    rows = {(r["view_id"], r["pass"]): r for r in captions_table(tmp_path)}
    assert all(rows[v, "caption"]["status"] == "ok" for v in views)
    assert rows[views[0], "caption"]["attempts"] == 2  # the expired line and its retry
    assert rows[views[4], "distill"]["status"] == "pending"  # rows of passes not run are kept


def test_online_and_batch_answers_agree(tmp_path):
    online, offline = tmp_path / "online", tmp_path / "batch"
    make_views(online, 3)
    make_views(offline, 3)
    reasoning = config(passes=("reasoning",))
    with ChatServer() as server:
        run_stage(
            "caption", online, reasoning, answers=AnswerSource(models=MODELS, endpoint=server.url)
        )
    run_stage(
        "caption",
        offline,
        reasoning,
        answers=AnswerSource(models=MODELS, export_batch=offline / "in.jsonl"),
    )
    answer_batch(offline / "in.jsonl", offline / "out.jsonl")
    run_stage(
        "caption",
        offline,
        reasoning,
        answers=AnswerSource(models=MODELS, import_batch=offline / "out.jsonl"),
    )
    texts = [
        [(r["text"], r["request_key"]) for r in captions_table(out)] for out in (online, offline)
    ]
    assert texts[0] == texts[1] and all(t for t, _ in texts[0])


def test_missing_crops_and_wrong_endpoints(tmp_path):
    rows = make_views(tmp_path, 2)
    (tmp_path / "render" / rows[0]["file"]).unlink()
    with ChatServer() as server:
        stats = run_stage(
            "caption",
            tmp_path,
            config(passes=("caption",)),
            answers=AnswerSource(models=MODELS, endpoint=server.url),
        )
    assert stats["passes"]["caption"]["ok"] == 1
    assert "cannot read the crop" in captions_table(tmp_path)[0]["reason"]
    with ChatServer() as server, pytest.raises(EndpointError, match="404"):
        run_stage(
            "caption",
            tmp_path,
            config(passes=("reasoning",)),
            answers=AnswerSource(models=MODELS, endpoint=server.url.replace("/v1", "/v2")),
        )
    with pytest.raises(ValueError, match="exactly one"):
        run_stage("caption", tmp_path, config(), answers=AnswerSource(models=MODELS))
    with pytest.raises(ValueError, match="no model"):
        run_stage(
            "caption",
            tmp_path,
            config(passes=("distill",)),
            answers=AnswerSource(models={"distill": "m"}, export_batch=Path("x.jsonl")),
        )


def test_the_command_line(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from puffin4m.cli import main

    make_views(tmp_path, 2)
    with ChatServer() as server:
        arguments = [
            "caption",
            str(tmp_path),
            "--endpoint",
            server.url,
            "--model",
            "m",
            "--model-reasoning",
            "big",
            "--passes",
            "reasoning,caption",
        ]
        result = CliRunner().invoke(main, arguments)
        assert result.exit_code == 0, result.output
        assert json.loads(result.stdout)["requests_sent"] == 4
        monkeypatch.delenv("NO_SUCH_KEY", raising=False)
        result = CliRunner().invoke(main, arguments + ["--api-key-env", "NO_SUCH_KEY"])
        assert result.exit_code == 2 and "NO_SUCH_KEY is not set" in result.output
        result = CliRunner().invoke(main, arguments[:4])
        assert result.exit_code == 2 and "no model named" in result.output
    rows = captions_table(tmp_path)
    assert {(r["pass"], r["model"]) for r in rows} == {("caption", "m"), ("reasoning", "big")}


def test_load_captions_gives_the_ok_texts(tmp_path):
    assert Layout(tmp_path).captions() == {}
    rows = make_views(tmp_path, 2)
    with ChatServer(faults=FaultPlan(rate=1.0, kinds=("missing_term",))) as server:
        run_stage(
            "caption",
            tmp_path,
            config(max_attempts=1),
            answers=AnswerSource(models=MODELS, endpoint=server.url),
        )
    found = Layout(tmp_path).captions()
    assert set(found) == {r["view_id"] for r in rows}
    assert all(set(texts) == {"caption", "distill"} for texts in found.values())


def test_the_cache_survives_a_torn_line(tmp_path):
    path = tmp_path / "cache.jsonl"
    path.write_text(json.dumps({"key": "a", "status": "ok"}) + "\n" + '{"key": "b", "sta')
    with ResponseCache(path) as cache:
        assert cache.torn_lines == 1 and set(cache.records) == {"a"}
        cache.append({"key": "c", "status": "ok"})
    with ResponseCache(path) as cache:
        assert set(cache.records) == {"a", "c"} and cache.torn_lines == 1


def test_backoff_honours_retry_after_and_jitters():
    policy = RetryPolicy(backoff_s=1.0, max_backoff_s=8.0)
    assert all(
        0.0 <= policy.delay(n) <= min(8.0, 2 ** (n - 1)) for n in range(1, 8) for _ in range(20)
    )
    assert 3.0 <= policy.delay(1, retry_after=3.0) <= 3.3
    assert policy.delay(1, retry_after=600.0) <= 8.8  # capped
    assert retry_after_seconds("2.5") == 2.5 and retry_after_seconds("soon") is None
    assert retry_after_seconds("Wed, 21 Oct 2015 07:28:10 GMT", now=1445412480.0) == 10.0


def test_the_key_is_the_content_of_the_request(tmp_path):
    body = {"model": "m", "messages": [{"role": "user", "content": "hi"}], "temperature": 0.2}
    assert request_key(body) == request_key(dict(reversed(list(body.items()))))
    assert request_key(body) != request_key({**body, "temperature": 0.3})
    image = tmp_path / "crop.jpg"
    image.write_bytes(encode_jpeg(np.full((8, 8, 3), 200, np.uint8)))
    data = chat_data("m", 'Describe "this" café', {"max_tokens": 9}, image)
    assert data == canonical_json(
        chat_body("m", 'Describe "this" café', {"max_tokens": 9}, image_data_url(image))
    )
