"""All plotting: curves shared by the commands, controller figures, simulation figures, the CAN
bus budget figure, and the identification and diagnosis reports.

Every figure is written to a file on a machine that may have no screen (the controller PC, CI),
so the headless Agg backend is selected here, once, before any submodule imports pyplot.
"""
import matplotlib

matplotlib.use("Agg")
