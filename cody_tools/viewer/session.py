"""One page's view of the browser: its own ``ViewerState``, scene nodes and GUI controls.

Every connected page gets a ``ClientSession`` drawn with that client's own viser scene and GUI
(``client.scene``, ``client.gui``), so one researcher's selection, colouring, checkpoint and
playback never move another's. The rollouts and latents are shared by every session, not copied.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from ..analysis.coloring import LABELS
from .cloud import SELECTION_RGB, CloudSlot
from .colors import legend_html
from .images import frame_image, thumbnail_grid
from .state import ViewerState

if TYPE_CHECKING:
    import viser

    Target = Union[viser.ClientHandle, viser.ViserServer]

FRAME_SCALE = 3  # the selected frame, enlarged
HINT = "Click a point to select a step."


def format_info(info: dict[str, Any]) -> str:
    """The panel's line about the selected step (``ViewerState.info()``) as markdown."""
    action = ", ".join(f"{a:+.3f}" for a in info["action"])
    return (f"**episode** {info['episode']} · **step** {info['step']} · **row** {info['row']}  \n"
            f"**reward** {info['reward']:.4f} · **action** [{action}]")


def header(state: ViewerState) -> str:
    """The panel's title lines: task, steps, projection, policy, and compare mode's agreement."""
    n_ep = len(np.unique(state.rollouts.episodes))
    lines = [f"**cody browse** · {state.task} · {len(state.rollouts)} steps in {n_ep} episodes · "
             f"{state.projection.upper()}"]
    if state.policy:
        lines.append(f"rollouts: {state.policy}")
    if state.compare:
        lines.append(f"neighbour agreement: {state.agreement():.1f} of {state.neighbour_count} "
                     f"(mean over {len(state.rollouts)} steps)")
    return "  \n".join(lines)


class ClientSession:
    """What one page shows, and the handlers of its clicks and controls.

    Every change goes through ``state`` under ``lock``; ``refresh_*`` redraws from it. One cloud
    is drawn, or two side by side in compare mode (``slots``; ``cloud``, ``marker``, ``near``
    and ``thumbs`` are the first one's).

    Args:
        target: whose scene and GUI to draw with: a ``viser.ClientHandle`` (one page), or the
            server itself (every page; the tests without a browser use this).
        state: this session's own state (e.g. ``template.fork()``).
    """

    def __init__(self, target: "Target", state: ViewerState) -> None:
        self.target = target
        self.state = state
        self.lock = threading.RLock()
        self.closed = False
        self._syncing = False        # True while code (not the user) moves the slider
        with self.lock:
            self._build_scene()
            self._build_gui()
            self.refresh_cloud()
            self.refresh_selection()

    # layout
    def _build_scene(self) -> None:
        scene, s = self.target.scene, self.state
        self.slots = [CloudSlot(scene, f"/cloud{j}", s) for j in range(2 if s.compare else 1)]
        first = self.slots[0]
        self.cloud, self.marker, self.near = first.cloud, first.marker, first.near
        self.link: Any = None
        if s.compare:  # joins the selected step's two points
            self.link = scene.add_line_segments("/link", np.zeros((1, 2, 3), np.float32), SELECTION_RGB,
                                                thickness=2.0, thickness_units="screen", visible=False)
        scene.on_click()(self._on_click)

    def _build_gui(self) -> None:
        gui, s = self.target.gui, self.state
        self.header = gui.add_markdown(header(s))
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
        self.info.content = format_info(s.info())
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

    # events (each runs on one of viser's worker threads; a closed session ignores late ones)
    def _on_click(self, event: Any) -> None:
        with self.lock:
            if not self.closed and self.state.pick(event.ray_origin, event.ray_direction) is not None:
                self.refresh_selection()

    def _on_coloring(self) -> None:
        with self.lock:
            if not self.closed:
                self.state.set_coloring(str(self.color_menu.value))
                self.refresh_cloud()

    def _on_checkpoint(self) -> None:
        with self.lock:
            if not self.closed:
                self.state.set_checkpoint(str(self.checkpoint_menu.value))
                self.refresh_cloud()
                self.refresh_selection()

    def _on_slider(self) -> None:
        if self._syncing:
            return
        with self.lock:
            if not self.closed:
                self.state.scrub(int(self.slider.value))
                self.refresh_selection()

    def _on_play(self) -> None:
        with self.lock:
            if not self.closed:
                playing = self.state.toggle_play()
                self.play.label = "Pause" if playing else "Play"
                self.refresh_selection()

    def _on_clear(self) -> None:
        with self.lock:
            if not self.closed:
                self.state.clear()
                self.play.label = "Play"
                self.refresh_selection()

    def tick(self) -> None:
        """One step of playback: advance the playing episode, stop at its end (no-op when paused)."""
        with self.lock:
            if self.closed or not self.state.playing:
                return
            if not self.state.advance():
                self.state.playing = False
                self.play.label = "Play"
            self.refresh_selection()

    def close(self) -> None:
        """Stop reacting: the page is gone (its scene nodes and controls went with its connection)."""
        with self.lock:
            self.closed = True
            self.state.playing = False
