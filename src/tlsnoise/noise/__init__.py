"""Noise characterisation of residual series (docs/method.md, step 7)."""
