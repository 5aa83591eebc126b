"""Mission files in and out: QGroundControl ``.plan``, QGC WPL 110 ``.waypoints``, plan.json."""
