"""cloud_mapper: see README (issue 3 builds this service)."""
