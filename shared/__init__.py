"""Shared contracts of cf-uavs-mtst: message schemas, key names, scenario, bus, geometry."""
