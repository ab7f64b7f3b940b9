"""The conveyor-belt machine service."""
