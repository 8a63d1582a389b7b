"""The viser wiring: draws a ``ViewerState`` and turns clicks and GUI events into state changes."""

from __future__ import annotations

import contextlib
import io
import threading
from typing import TYPE_CHECKING, Any

import numpy as np

from ..analysis.coloring import LABELS
from .colors import legend_html
from .images import frame_image, thumbnail_grid
from .state import ViewerState

if TYPE_CHECKING:
    import viser

SELECTION_RGB = (230, 30, 30)
NEIGHBOUR_RGB = (255, 60, 200)
PLAY_FPS = 8.0
FRAME_SCALE = 3  # the selected frame, enlarged
HINT = "Click a point to select a step."


def _format_info(info: dict[str, Any]) -> str:
    action = ", ".join(f"{a:+.3f}" for a in info["action"])
    return (f"**episode** {info['episode']} · **step** {info['step']} · **row** {info['row']}  \n"
            f"**reward** {info['reward']:.4f} · **action** [{action}]")


class BrowseApp:
    """A running browser: one viser server drawing one shared ``ViewerState``.

    Every change goes through the state under ``lock``; ``refresh_*`` redraws from it.

    Args:
        state: what to show.
        server: a started viser server.
    """

    def __init__(self, state: ViewerState, server: "viser.ViserServer") -> None:
        self.state = state
        self.server = server
        self.lock = threading.RLock()
        self._syncing = False        # True while code (not the user) moves the slider
        self._drawn_episode: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._build_scene()
        self._build_gui()
        self.refresh_cloud()
        self.refresh_selection()
        self._player = threading.Thread(target=self._play_loop, name="cody-browse-play", daemon=True)
        self._player.start()

    # layout
    def _build_scene(self) -> None:
        scene, s = self.server.scene, self.state
        self.server.initial_camera.position = (1.7, -1.7, 1.2)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.cloud = scene.add_point_cloud("/latents", s.points, s.colors(), point_size=s.point_size,
                                           point_shape="circle")
        self.marker = scene.add_icosphere("/selection", radius=1.5 * s.point_size, color=SELECTION_RGB,
                                          visible=False, cast_shadow=False, receive_shadow=False)
        self.near = scene.add_point_cloud("/neighbours", np.zeros((1, 3), np.float32), NEIGHBOUR_RGB,
                                          point_size=1.6 * s.point_size, point_shape="circle", visible=False)
        self.path: Any = None
        scene.on_click()(self._on_click)

    def _build_gui(self) -> None:
        gui, s = self.server.gui, self.state
        gui.configure_theme(control_width="large", show_share_button=False)
        gui.main_panel.dock_right()  # beside the scene, not over it
        gui.main_panel.set_width(400)
        n_ep = len(np.unique(s.rollouts.episodes))
        gui.add_markdown(f"**cody browse** · {s.task} · {len(s.rollouts)} steps in {n_ep} episodes · "
                         f"{s.projection.upper()}")
        self.checkpoint_menu = None
        if len(s.views) > 1:
            self.checkpoint_menu = gui.add_dropdown("Checkpoint", [v.name for v in s.views],
                                                    initial_value=s.view.name)
            self.checkpoint_menu.on_update(lambda _: self._on_checkpoint())
        self.color_menu = gui.add_dropdown("Colour by", s.colorings, initial_value=s.coloring,
                                           hint=", ".join(f"{k}: {v}" for k, v in LABELS.items())
                                           + "; then the state variables of the task")
        self.color_menu.on_update(lambda _: self._on_coloring())
        self.legend = gui.add_html(legend_html(s.point_values(), s.coloring, s.coloring_label))
        with gui.add_folder("Selected step"):
            self.info = gui.add_markdown(HINT)
            blank = np.zeros(s.rollouts.frames.shape[1:], np.uint8)
            self.frame = gui.add_image(frame_image(blank, FRAME_SCALE), label="frame", visible=False)
            self.slider = gui.add_slider("Step", min=0, max=max(1, len(s.episode_rows()) - 1), step=1,
                                         initial_value=0)
            self.slider.on_update(lambda _: self._on_slider())
            self.play = gui.add_button("Play")
            self.play.on_click(lambda _: self._on_play())
            self.clear_button = gui.add_button("Clear selection")
            self.clear_button.on_click(lambda _: self._on_clear())
            self.near_label = gui.add_markdown(f"**{s.k} nearest in latent space**", visible=False)
            self.thumbs = gui.add_image(thumbnail_grid(np.zeros((1, 3, 8, 8), np.uint8)),
                                        label="neighbours", visible=False)

    # drawing
    def refresh_cloud(self) -> None:
        """Redraw the point cloud's positions and colours, and the legend."""
        s = self.state
        self.cloud.points = s.points
        self.cloud.colors = s.colors()
        self.legend.content = legend_html(s.point_values(), s.coloring, s.coloring_label)

    def refresh_selection(self) -> None:
        """Redraw the selection marker, neighbours, trajectory, frame panel and slider."""
        s = self.state
        selected = s.selected is not None
        self.marker.visible = selected
        self.near.visible = selected and len(s.neighbours) > 0
        self.frame.visible = self.thumbs.visible = self.near_label.visible = selected
        self._draw_trajectory()
        if not selected:
            self.info.content = HINT
            return
        i = s.selected
        self.marker.position = tuple(float(x) for x in s.points[i])
        if len(s.neighbours):
            self.near.points = s.points[s.neighbours]
            self.near.colors = np.tile(np.array(NEIGHBOUR_RGB, np.uint8), (len(s.neighbours), 1))
            self.thumbs.image = thumbnail_grid(s.rollouts.frames[s.neighbours])
        self.frame.image = frame_image(s.rollouts.frames[i], FRAME_SCALE)
        self.info.content = _format_info(s.info())
        self._syncing = True
        try:
            self.slider.max = max(1, len(s.episode_rows()) - 1)
            self.slider.value = s.position
        finally:
            self._syncing = False

    def _draw_trajectory(self) -> None:
        s = self.state
        key = (s.checkpoint, s.episode) if s.selected is not None else None
        if key == self._drawn_episode:
            return
        if self.path is not None:
            self.path.remove()
            self.path = None
        traj = s.trajectory() if key is not None else np.zeros((0, 3))
        if len(traj) >= 2:
            # segments from light (episode start) to dark (its end) show the direction of time
            shade = np.linspace(200, 20, len(traj) - 1).round().astype(np.uint8)
            colors = np.repeat(np.stack([shade] * 3, axis=1)[:, None, :], 2, axis=1)
            self.path = self.server.scene.add_line_segments(
                "/trajectory", np.stack([traj[:-1], traj[1:]], axis=1), colors, thickness=2.0,
                thickness_units="screen")
        self._drawn_episode = key

    # events
    def _on_click(self, event: Any) -> None:
        with self.lock:
            if self.state.pick(event.ray_origin, event.ray_direction) is not None:
                self.refresh_selection()

    def _on_coloring(self) -> None:
        with self.lock:
            self.state.set_coloring(str(self.color_menu.value))
            self.refresh_cloud()

    def _on_checkpoint(self) -> None:
        with self.lock:
            self.state.set_checkpoint(str(self.checkpoint_menu.value))
            self.refresh_cloud()
            self.refresh_selection()

    def _on_slider(self) -> None:
        if self._syncing:
            return
        with self.lock:
            self.state.scrub(int(self.slider.value))
            self.refresh_selection()

    def _on_play(self) -> None:
        with self.lock:
            playing = self.state.toggle_play()
            self.play.label = "Pause" if playing else "Play"
            self.refresh_selection()

    def _on_clear(self) -> None:
        with self.lock:
            self.state.clear()
            self.play.label = "Play"
            self.refresh_selection()

    def _play_loop(self) -> None:
        while not self._stop.wait(1.0 / PLAY_FPS):
            with self.lock:
                if not self.state.playing:
                    continue
                if not self.state.advance():
                    self.state.playing = False
                    self.play.label = "Play"
                self.refresh_selection()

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
        self.server.stop()


def start_app(state: ViewerState, host: str, port: int) -> BrowseApp:
    """Start a viser server on ``host:port`` and draw ``state`` in it (viser is imported here)."""
    import viser

    with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own address panel
        server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        return BrowseApp(state, server)
    except BaseException:
        server.stop()
        raise
