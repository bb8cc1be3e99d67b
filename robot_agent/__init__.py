"""robot_agent: see README (issue 3 builds this service)."""
