"""Control: the tent-basis muscle controller (layout, presets), the march/pause gait, files."""
