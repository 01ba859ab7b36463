"""Reading and writing the planner's files: marker files, recorded cases, images.

The records the core works on (``geometry.markers.MarkerSet``) are the core's; io reads and writes
them. Plots of a calibration are ``workflow.plots`` (they draw a workflow result)."""
