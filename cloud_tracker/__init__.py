"""cloud_tracker: see README (issue 3 builds this service)."""
