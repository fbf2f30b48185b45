"""The cf-uavs-mtst services: each subpackage is one kind of process."""
