"""The browser seat (``coplay serve``): a person plays one axis of the maze in a web page.

- ``coplay.web.messages``: what a page may send, checked;
- ``coplay.web.rate_limit``: how often one page may send;
- ``coplay.web.sessions``: one browser session (a ``coplay.live.LiveSession`` on a paced tray) and the hub of them;
- ``coplay.web.server``: the Starlette app and how ``coplay serve`` runs it under uvicorn;
- ``coplay.web.tls``: a self-signed certificate for ``--tls``.

A seat's live link between the server's event loop and the game's thread is ``partners.link`` (beside the
``BrowserHuman`` that reads it), and the simulated tray played in real time is ``coplay.physics.paced_tray``.
Importing this package loads none of them.
"""
