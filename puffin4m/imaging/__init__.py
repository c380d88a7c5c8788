"""Imaging: panorama decoding and tone mapping, the anti-aliased renderer, gravity alignment
and the synthesised demo panoramas. Functions of pixels; they know nothing of stages or OUT.
"""
