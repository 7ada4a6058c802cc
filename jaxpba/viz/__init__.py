"""Pictures of simulations: diagnostics plots, animations (GIF/MP4/PNG grid), fitting plots.

Optional extra: ``pip install 'jaxpba[viz]'`` (matplotlib + pillow). Matplotlib is
imported lazily, on the first drawing call (an ImportError naming the extra if it is
missing), and drawn on its own Agg canvas (no GUI); MP4 needs ``ffmpeg`` on PATH.
Host side only: call these outside ``jit`` on concrete arrays.

Array-level helpers (survive API changes of the physics families):
:func:`animate_particles` (F, N, 3) + spring edges, :func:`animate_mesh` (F, N, 3) +
triangles/tets coloured per element, :func:`animate_rigid` centres + quaternions + shapes,
:func:`animate_field` (F, nx, ny) + tracers, :func:`plot_diagnostics`,
:func:`plot_fit_history`, :func:`plot_parameters`, :func:`plot_trajectory_fit`.

One-call helpers from a scene and trajectory: :func:`animate`, :func:`frame_grid`,
:func:`plot_energy`. In a notebook, returned figures display inline; ``show(path)``
displays a written GIF/PNG/MP4.

Example::

    import jaxpba as jp, jaxpba.viz as viz
    scene = jp.cloth(8)
    traj = jp.simulate(scene, scene.initial_state(), 1e-4, 400, save_every=50)
    viz.plot_energy(scene, traj, "energy.png")        # energies, drift, momenta
    viz.animate(scene, traj, "cloth.gif")             # or .mp4 (ffmpeg), .png (frame grid)
"""
from ._backend import VIZ_HINT, ffmpeg_available, show
from .animation import animate_field, animate_mesh, animate_particles, animate_rigid
from .geometry import boundary_faces, box_mesh, convex_hull_mesh, quat_to_matrix, rigid_shapes
from .plots import (flatten_params, history_arrays, plot_diagnostics, plot_fit_history, plot_parameters,
                    plot_trajectory_fit)
from .scenes import (animate, energy_series, fem_element_values, fluid_frames, frame_grid, plot_energy,
                     scene_kind, spring_edges)

__all__ = ["animate", "frame_grid", "plot_energy", "energy_series", "scene_kind",
           "animate_particles", "animate_mesh", "animate_rigid", "animate_field",
           "plot_diagnostics", "plot_fit_history", "plot_parameters", "plot_trajectory_fit",
           "history_arrays", "flatten_params", "spring_edges", "fem_element_values", "fluid_frames",
           "rigid_shapes", "boundary_faces", "box_mesh", "convex_hull_mesh", "quat_to_matrix",
           "ffmpeg_available", "show", "VIZ_HINT"]
