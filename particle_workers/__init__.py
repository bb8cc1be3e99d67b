"""particle_workers: see README (issue 3 builds this service)."""
