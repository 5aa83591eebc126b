"""3D maps in local NED metres: boxes and vertical cylinders, the grid function M of eq. 2-3."""
