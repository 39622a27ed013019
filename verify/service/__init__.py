"""The verification service (`sailverify serve`): jobs over HTTP, a job store, a web page.

Needs the ``service`` extra (``pip install -e '.[service]'``).
"""
