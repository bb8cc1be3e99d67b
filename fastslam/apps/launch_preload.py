"""Imported by the launcher's fork server only (fastslam.apps.launch), never by a service:
importing it imports every service and loads every compiled kernel (compiling them the first
time), so that the processes forked from the server start with them in memory."""

import cloud_mapper.service
import cloud_tracker.service
import fastslam.apps.cli
import particle_workers.service
import robot_agent.service
from fastslam.core.warmup import warm_up

warm_up()

del cloud_mapper, cloud_tracker, fastslam, particle_workers, robot_agent
