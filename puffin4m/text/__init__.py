"""Text: the sentence formats shared with Puffin's training code, the training tasks, the prompt
templates, and what each model pass asks and accepts as an answer.
"""
