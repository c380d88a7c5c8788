"""Outputs: the dataset formats written for training code (WebDataset tar shards, Puffin's
training layout) and the helpers that read them back.

`WRITERS` is the registry of formats: each writer takes a `dataset.Dataset` and a destination
(`DatasetWriter`); the shards stage writes "webdataset", `puffin4m export --layout NAME` any.
"""

from puffin4m.outputs.dataset import DatasetWriter
from puffin4m.outputs.puffin import PuffinWriter
from puffin4m.outputs.webdataset import WebDatasetWriter

WRITERS: dict[str, DatasetWriter] = {
    writer.name: writer for writer in (WebDatasetWriter(), PuffinWriter())
}
