"""freeshell-fab: fabricate curved thin shells as flat 4D-printed plates (FreeShell).

The data flow is the architecture: mesh -> layout -> plate -> toolpaths -> G-code -> printer.
Each stage lives in its own module and has a typed result that can be saved on its own.
"""

__version__ = "0.1.0"
