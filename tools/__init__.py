"""The programs behind the ``p3dx`` command. Installed as ``p3dx.tools``."""
