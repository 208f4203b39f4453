"""Named, documented experiment presets. Each preset says how to run it and what it should reach."""
