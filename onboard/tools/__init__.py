"""Host tools (profiler): may import bench, planners and export; the flashed runtime never imports them."""
