"""Mitsuba XML scenes, shipped inside the wheel as `lumo.scenes`."""
