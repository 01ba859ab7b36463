"""Reading and writing the planner's files: marker files, recorded cases, images."""
