"""``localmap view``: a live web page of the local map, served from Zenoh.

:mod:`~localmap.viewer.frames` (binary frames, no I/O), :mod:`~localmap.viewer.state`
(figures and banners, no I/O), :mod:`~localmap.viewer.hub` (latest-only fan-out to pages) and
:mod:`~localmap.viewer.server` (Zenoh subscriptions and the HTTP + WebSocket server); the page
itself is ``static/`` (plain HTML, CSS and JS, no build step).
"""
