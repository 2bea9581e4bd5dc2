"""Pictures: the colour code (:mod:`lqh.viz.colours`), a scene drawn by polyscope (:mod:`lqh.viz.render`),
a figure laid out with matplotlib (:mod:`lqh.viz.compose`) and the paper's figures (:mod:`lqh.viz.figures`)."""
