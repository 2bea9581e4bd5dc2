"""Pictures: the displacement colormap and the paper's figures."""
