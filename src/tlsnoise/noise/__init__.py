"""Noise characterisation of residual series (SPEC section 4)."""
