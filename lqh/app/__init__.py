"""The interactive polyscope app (``lqh-app``, ``python app.py``): viewer, session state and solver process."""
