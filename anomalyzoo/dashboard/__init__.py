"""The dashboard: a live page served by ``task=stream`` (live.py) and the same page for a
finished run or stream directory (``task=dashboard``, replay.py); server.py is the web
server both use. Needs the ``dashboard`` extra (starlette, uvicorn)."""
