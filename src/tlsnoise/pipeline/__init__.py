"""The whole jobs on top of the library: one scan's analysis, streaming, the executors, campaigns,
the calibration curve and the demo (docs/method.md).  The CLI calls these."""
