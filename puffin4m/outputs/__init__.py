"""Outputs: the dataset formats written for training code (WebDataset tar shards, Puffin's
training layout) and the helpers that read them back.
"""
