"""Provenance: the models asked for and served per pass, the templates and their hashes, the
tool version, config hash and seed."""

import dataclasses

import puffin4m
from puffin4m.engine import tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.layout import Layout
from puffin4m.outputs import provenance
from puffin4m.stages import aesthetic
from puffin4m.text.prompts import load_prompt


def test_models_are_counted_per_pass_as_asked_for_and_as_served(tmp_path):
    rows = [
        {
            "view_id": f"v{i}",
            "pass": "caption",
            "status": "ok",
            "text": "A room.",
            "model": "qwen-vl-7b",
            "served_model": "Qwen/Qwen2.5-VL-7B-Instruct",
            "template": "caption",
            "template_hash": "abc123abc123",
        }
        for i in range(3)
    ]
    rows.append({"view_id": "v3", "pass": "caption", "status": "failed", "model": "qwen-vl-7b"})
    rows.append(
        {
            "view_id": "v0",
            "pass": "distill",
            "status": "ok",
            "text": "A room.",
            "model": "qwen-7b",
            "served_model": "qwen-7b",
            "template": "distill",
            "template_hash": "def456def456",
        }
    )
    layout = Layout(tmp_path)
    tables.write_table(layout.captions_table, rows, tables.CAPTIONS)
    scores = [
        {
            "view_id": "v0",
            "group_id": "g0",
            "member": 0,
            "criterion": "subject_emphasis",
            "status": "ok",
            "score": 5,
            "scorer": aesthetic.OFFLINE_SCORER,
            "via": "offline",
        }
    ]
    tables.write_table(layout.aesthetic_scores, scores, tables.AESTHETIC_SCORES)
    assert provenance.model_use(layout) == [
        {
            "stage": "aesthetic",
            "pass": "subject_emphasis",
            "requested": aesthetic.OFFLINE_SCORER,
            "served": None,
            "answers": 1,
        },
        {
            "stage": "caption",
            "pass": "caption",
            "requested": "qwen-vl-7b",
            "served": "Qwen/Qwen2.5-VL-7B-Instruct",
            "answers": 3,
        },
        {
            "stage": "caption",
            "pass": "distill",
            "requested": "qwen-7b",
            "served": "qwen-7b",
            "answers": 1,
        },
    ]
    templates = provenance.template_use(layout)
    assert templates["caption"] == "abc123abc123" and templates["distill"] == "def456def456"
    assert templates["chat_generation"] == load_prompt("chat_generation").hash


def test_the_block_names_the_tool_version_config_hash_and_seed(tmp_path):
    config = PipelineConfig(seed=3)
    block = provenance.provenance(Layout(tmp_path), config)
    assert block["tool"] == {"name": "puffin4m", "version": puffin4m.__version__}
    assert block["config"]["seed"] == 3 and len(block["config"]["hash"]) == 12
    assert block["config"]["hash"] == provenance.config_hash(PipelineConfig(seed=3))
    assert block["config"]["hash"] != provenance.config_hash(dataclasses.replace(config, seed=4))
    assert block["models"] == []
