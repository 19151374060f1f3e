"""The browser seat (``coplay serve``): a person plays one axis of the maze in a web page.

- ``coplay.web.messages``: what a page may send, checked;
- ``coplay.web.link``: a seat's live link between the server's event loop and the game's thread;
- ``coplay.web.paced_tray``: the simulated tray played in real time, its states streamed;
- ``coplay.web.sessions``: one browser session (a ``coplay.live.LiveSession`` on a paced tray) and the hub of them;
- ``coplay.web.server``: the Starlette app and how ``coplay serve`` runs it under uvicorn;
- ``coplay.web.tls``: a self-signed certificate for ``--tls``.

Importing this package loads none of them.
"""
