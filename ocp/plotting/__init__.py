from .figures import *  # noqa: F401,F403  (temporary skeleton)
from .figures import animate, ffmpeg_path, mp4_available, plot_convergence, plot_keyframe_errors, plot_trajectories, save_pictures  # noqa: F401
