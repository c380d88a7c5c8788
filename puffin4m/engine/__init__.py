"""Engine: what runs the stages without knowing what they compute: the frozen validated config,
executors, chunks of work, atomic outputs and the table schemas.
"""
