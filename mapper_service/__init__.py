"""The mapper service: each laser scan becomes a local occupancy grid, published on Zenoh.

``mapper_service.core`` is the mapper's logic, sans-I/O (events with their times in, what to
publish out; its stages in ``core.STAGES``); ``mapper_service.grid`` is the pure NumPy kernel
(no Zenoh, no clock, no logging); ``mapper_service.service`` owns the session, the threads and
the clocks, and only turns subscriptions into the core's events and its outputs into puts.
"""
