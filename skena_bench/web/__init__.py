"""Pages served locally for people: ``skena-bench play`` (a person plays val episodes in a browser).

Needs the ``web`` extra (``pip install skena-bench[web]``: FastAPI and uvicorn); nothing here is imported by the rest
of skena-bench.
"""
