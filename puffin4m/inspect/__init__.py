"""Inspect: what a person looks at: camera overlays, contact sheets and the HTML report."""
