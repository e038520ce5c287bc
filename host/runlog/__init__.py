"""The run log's format, its writer and its one reader side by side, and what is
drawn or exported from it (the run's figure, the MATLAB file)."""
