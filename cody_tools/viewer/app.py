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
CAMERA = (1.7, -1.7, 1.2)            # one cloud
COMPARE_CAMERA = (0.3, -4.4, 2.2)    # two clouds side by side along x
LABEL_HEIGHT = 1.15                  # a cloud's name, above its cube [-1, 1]^3


def _format_info(info: dict[str, Any]) -> str:
    action = ", ".join(f"{a:+.3f}" for a in info["action"])
    return (f"**episode** {info['episode']} · **step** {info['step']} · **row** {info['row']}  \n"
            f"**reward** {info['reward']:.4f} · **action** [{action}]")


def _header(state: ViewerState) -> str:
    n_ep = len(np.unique(state.rollouts.episodes))
    lines = [f"**cody browse** · {state.task} · {len(state.rollouts)} steps in {n_ep} episodes · "
             f"{state.projection.upper()}"]
    if state.policy:
        lines.append(f"rollouts: {state.policy}")
    if state.compare:
        lines.append(f"neighbour agreement: {state.agreement():.1f} of {state.neighbour_count} "
                     f"(mean over {len(state.rollouts)} steps)")
    return "  \n".join(lines)


class CloudSlot:
    """The scene nodes of one drawn cloud, under a frame node that places it in the world.

    The frame holds the points, the selection marker, the neighbours, the selected episode's
    trajectory and the checkpoint's name, all in the cloud's own coordinates.

    Args:
        server: the viser server.
        root: the frame's scene name (e.g. ``/cloud0``).
        state: the state, for sizes and the first colours.
    """

    def __init__(self, server: "viser.ViserServer", root: str, state: ViewerState) -> None:
        scene, size = server.scene, state.point_size
        self.server = server
        self.root = root
        self.view: int | None = None
        self.frame = scene.add_frame(root, show_axes=False)
        self.cloud = scene.add_point_cloud(f"{root}/latents", state.points, state.colors(), point_size=size,
                                           point_shape="circle")
        self.marker = scene.add_icosphere(f"{root}/selection", radius=1.5 * size, color=SELECTION_RGB,
                                          visible=False, cast_shadow=False, receive_shadow=False)
        self.near = scene.add_point_cloud(f"{root}/neighbours", np.zeros((1, 3), np.float32), NEIGHBOUR_RGB,
                                          point_size=1.6 * size, point_shape="circle", visible=False)
        self.label = scene.add_label(f"{root}/name", " ", position=(0.0, 0.0, LABEL_HEIGHT),
                                     anchor="bottom-center", visible=False)
        self.path: Any = None
        self._drawn: tuple[int, int] | None = None

    def show_view(self, state: ViewerState, view: int | None, colors: np.ndarray) -> None:
        """Draw view ``view`` of the state at its offset (None: hide this slot)."""
        self.view = view
        self.frame.visible = view is not None
        if view is None:
            return
        self.frame.position = tuple(float(x) for x in state.offset(view))
        self.cloud.points = state.views[view].points
        self.cloud.colors = colors
        self.label.text = state.views[view].name
        self.label.visible = state.side_by_side

    def show_selection(self, state: ViewerState) -> None:
        """Draw the selected step, its neighbours in this view's latent space, and its episode."""
        selected = self.view is not None and state.selected is not None
        neighbours = state.neighbour_sets.get(self.view, np.zeros(0, np.int64)) if selected else []
        self.marker.visible = selected
        self.near.visible = selected and len(neighbours) > 0
        self._draw_trajectory(state if selected else None)
        if not selected:
            return
        points = state.views[self.view].points
        self.marker.position = tuple(float(x) for x in points[state.selected])
        if len(neighbours):
            self.near.points = points[neighbours]
            self.near.colors = np.tile(np.array(NEIGHBOUR_RGB, np.uint8), (len(neighbours), 1))

    def _draw_trajectory(self, state: ViewerState | None) -> None:
        key = (self.view, state.episode) if state is not None else None
        if key == self._drawn:
            return
        if self.path is not None:
            self.path.remove()
            self.path = None
        traj = state.trajectory(self.view) if state is not None else np.zeros((0, 3))
        if len(traj) >= 2:
            # segments from light (episode start) to dark (its end) show the direction of time
            shade = np.linspace(200, 20, len(traj) - 1).round().astype(np.uint8)
            colors = np.repeat(np.stack([shade] * 3, axis=1)[:, None, :], 2, axis=1)
            self.path = self.server.scene.add_line_segments(
                f"{self.root}/trajectory", np.stack([traj[:-1], traj[1:]], axis=1), colors, thickness=2.0,
                thickness_units="screen")
        self._drawn = key


class BrowseApp:
    """A running browser: one viser server drawing one shared ``ViewerState``.

    Every change goes through the state under ``lock``; ``refresh_*`` redraws from it. One cloud
    is drawn, or two side by side in compare mode (``slots``; ``cloud``, ``marker``, ``near``
    and ``thumbs`` are the first one's).

    Args:
        state: what to show.
        server: a started viser server.
    """

    def __init__(self, state: ViewerState, server: "viser.ViserServer") -> None:
        self.state = state
        self.server = server
        self.lock = threading.RLock()
        self._syncing = False        # True while code (not the user) moves the slider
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
        self.server.initial_camera.position = COMPARE_CAMERA if s.compare else CAMERA
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.slots = [CloudSlot(self.server, f"/cloud{j}", s) for j in range(2 if s.compare else 1)]
        first = self.slots[0]
        self.cloud, self.marker, self.near = first.cloud, first.marker, first.near
        self.link: Any = None
        if s.compare:  # joins the selected step's two points
            self.link = scene.add_line_segments("/link", np.zeros((1, 2, 3), np.float32), SELECTION_RGB,
                                                thickness=2.0, thickness_units="screen", visible=False)
        scene.on_click()(self._on_click)

    def _build_gui(self) -> None:
        gui, s = self.server.gui, self.state
        gui.configure_theme(control_width="large", show_share_button=False)
        gui.main_panel.dock_right()  # beside the scene, not over it
        gui.main_panel.set_width(400)
        self.header = gui.add_markdown(_header(s))
        self.checkpoint_menu = None
        if len(s.views) > 1:
            self.checkpoint_menu = gui.add_dropdown("Checkpoint", s.choices, initial_value=s.choice)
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
            self.shared = gui.add_markdown(" ", visible=False)
            self.slider = gui.add_slider("Step", min=0, max=max(1, len(s.episode_rows()) - 1), step=1,
                                         initial_value=0)
            self.slider.on_update(lambda _: self._on_slider())
            self.play = gui.add_button("Play")
            self.play.on_click(lambda _: self._on_play())
            self.clear_button = gui.add_button("Clear selection")
            self.clear_button.on_click(lambda _: self._on_clear())
            self.near_labels, self.strips = [], []
            for _ in self.slots:
                self.near_labels.append(gui.add_markdown(f"**{s.k} nearest in latent space**", visible=False))
                self.strips.append(gui.add_image(thumbnail_grid(np.zeros((1, 3, 8, 8), np.uint8)),
                                                 label="neighbours", visible=False))
        self.near_label, self.thumbs = self.near_labels[0], self.strips[0]

    # drawing
    def refresh_cloud(self) -> None:
        """Redraw the shown clouds (positions, colours, offsets, names) and the legend."""
        s = self.state
        colors = s.colors()
        for j, slot in enumerate(self.slots):
            slot.show_view(s, s.shown[j] if j < len(s.shown) else None, colors)
        self.legend.content = legend_html(s.point_values(), s.coloring, s.coloring_label)

    def refresh_selection(self) -> None:
        """Redraw the selection markers, neighbours, trajectories, link, frame panel and slider."""
        s = self.state
        selected = s.selected is not None
        for slot in self.slots:
            slot.show_selection(s)
        self._draw_link()
        self.frame.visible = selected
        self.shared.visible = selected and s.side_by_side
        self._draw_strips()
        if not selected:
            self.info.content = HINT
            return
        i = s.selected
        self.frame.image = frame_image(s.rollouts.frames[i], FRAME_SCALE)
        self.info.content = _format_info(s.info())
        if s.side_by_side:
            self.shared.content = (f"**{s.shared_count()} of {s.neighbour_count} shared**: nearest neighbours "
                                   f"of this step in both latent spaces")
        self._syncing = True
        try:
            self.slider.max = max(1, len(s.episode_rows()) - 1)
            self.slider.value = s.position
        finally:
            self._syncing = False

    def _draw_link(self) -> None:
        s = self.state
        if self.link is None:
            return
        self.link.visible = s.side_by_side and s.selected is not None
        if self.link.visible:
            ends = [s.world_points(v)[s.selected] for v in s.shown]
            self.link.points = np.stack(ends)[None].astype(np.float32)

    def _draw_strips(self) -> None:
        """The neighbours' frames of every drawn cloud, each strip under its checkpoint's name."""
        s = self.state
        for slot, label, strip in zip(self.slots, self.near_labels, self.strips):
            neighbours = s.neighbour_sets.get(slot.view) if slot.view is not None else None
            label.visible = strip.visible = neighbours is not None and s.selected is not None
            if not label.visible:
                continue
            label.content = (f"**{s.views[slot.view].name}** · {len(neighbours)} nearest in its latent space"
                             if s.compare else f"**{s.k} nearest in latent space**")
            if len(neighbours):
                strip.image = thumbnail_grid(s.rollouts.frames[neighbours])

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
