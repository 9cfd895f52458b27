"""The world the controller acts on: stage, membrane contact, sensors, head motion, noise."""
