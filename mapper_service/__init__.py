"""The mapper service: each laser scan becomes a local occupancy grid, published on Zenoh.

``mapper_service.grid`` is the pure NumPy kernel (no Zenoh, no clock, no logging);
``mapper_service.service`` owns the session, the threads and time.
"""
