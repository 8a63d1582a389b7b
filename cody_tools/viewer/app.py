"""The viser server: one ``ClientSession`` per connected page, built on connect, dropped on disconnect."""

from __future__ import annotations

import contextlib
import io
import threading
from typing import TYPE_CHECKING, Callable

from .session import ClientSession
from .state import ViewerState

if TYPE_CHECKING:
    import viser

PLAY_FPS = 8.0
CAMERA = (1.7, -1.7, 1.2)            # one cloud
COMPARE_CAMERA = (0.3, -4.4, 2.2)    # two clouds side by side along x


class BrowseApp:
    """A running browser: a viser server that gives every page its own session.

    ``template`` is what a new page first sees; each page's session draws a fork of it
    (``ViewerState.fork``: the same rollouts and latents, its own selection and colouring) with
    its client's own scene and GUI. A page that disconnects loses its session: it is closed and
    dropped from ``sessions``, and nothing else refers to it.

    Args:
        template: the state a new page starts from (never changed by a page).
        server: a started viser server.
        log: called with a line when a page connects or leaves (None: silent).
    """

    def __init__(self, template: ViewerState, server: "viser.ViserServer",
                 log: Callable[[str], None] | None = None) -> None:
        self.template = template
        self.server = server
        self.log = log
        self.sessions: dict[int, ClientSession] = {}
        self._sessions_lock = threading.Lock()
        self._stop = threading.Event()
        if template.compare:
            template.agreement()   # once, before any page: every fork shares it
        server.initial_camera.position = COMPARE_CAMERA if template.compare else CAMERA
        server.initial_camera.look_at = (0.0, 0.0, 0.0)
        server.gui.configure_theme(control_width="large", show_share_button=False)
        server.gui.main_panel.dock_right()  # beside the scene, not over it
        server.gui.main_panel.set_width(400)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._player = threading.Thread(target=self._play_loop, name="cody-browse-play", daemon=True)
        self._player.start()

    # pages
    def _on_connect(self, client: "viser.ClientHandle") -> None:
        session = ClientSession(client, self.template.fork())
        with self._sessions_lock:
            self.sessions[client.client_id] = session
            # a page that left while its session was being built: its disconnect found nothing
            gone = client.client_id not in self.server.get_clients()
            if gone:
                del self.sessions[client.client_id]
            count = len(self.sessions)
        if gone:
            session.close()
        elif self.log is not None:
            self.log(f"page {client.client_id} connected ({count} open)")

    def _on_disconnect(self, client: "viser.ClientHandle") -> None:
        with self._sessions_lock:
            session = self.sessions.pop(client.client_id, None)
            count = len(self.sessions)
        if session is None:
            return
        session.close()
        if self.log is not None:
            self.log(f"page {client.client_id} left ({count} open)")

    def session(self, client_id: int | None = None) -> ClientSession:
        """The session of a page (default: the only one).

        Raises:
            KeyError: no such page, or no ``client_id`` while not exactly one page is open.
        """
        with self._sessions_lock:
            if client_id is not None:
                return self.sessions[client_id]
            if len(self.sessions) != 1:
                raise KeyError(f"{len(self.sessions)} pages are open; name one by client id")
            return next(iter(self.sessions.values()))

    def open_session(self, target: "viser.ClientHandle | viser.ViserServer") -> ClientSession:
        """Draw a new session of the template with ``target``'s scene and GUI and play it.

        Pages get theirs on connect; this is for drawing without a browser (``target`` the
        server), as the tests do. It is played with the pages' sessions, under the key -1.
        """
        session = ClientSession(target, self.template.fork())
        with self._sessions_lock:
            self.sessions[getattr(target, "client_id", -1)] = session
        return session

    def _play_loop(self) -> None:
        while not self._stop.wait(1.0 / PLAY_FPS):
            with self._sessions_lock:
                sessions = list(self.sessions.values())
            for session in sessions:
                session.tick()

    # lifetime
    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        """Address of the page."""
        host = self.server.get_host()
        host = {"0.0.0.0": "localhost", "::": "localhost", "": "localhost"}.get(host, host)
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/"

    def stop(self) -> None:
        """Stop playing and shut the server down."""
        self._stop.set()
        self._player.join(timeout=2.0)
        with self._sessions_lock:
            sessions, self.sessions = list(self.sessions.values()), {}
        for session in sessions:
            session.close()
        self.server.stop()


def start_app(template: ViewerState, host: str, port: int,
              log: Callable[[str], None] | None = None) -> BrowseApp:
    """Start a viser server on ``host:port`` that serves ``template`` to every page (viser is imported here)."""
    import viser

    with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own address panel
        server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        return BrowseApp(template, server, log)
    except BaseException:
        server.stop()
        raise
