"""The applications: process bags, make sample bags, evaluate, replay and record, the demo,
training; each `orstereo_ros/<name>.py` entry module parses its command line and calls one."""
