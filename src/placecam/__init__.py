"""placecam: place-specific camera selection for multi-camera visual localization.

Implements Hausler et al., "Improving Worst Case Visual Localization Coverage via
Place-specific Sub-selection in Multi-camera Systems", RA-L 2022.
"""

__version__ = "0.1.0"
