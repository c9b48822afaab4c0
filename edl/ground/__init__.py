"""The ground segment (pre-launch): bank planning over the onboard maps (``plan``), its training-view
renderer (``pyrender_view``), the bank cache (``cache``) and the open-loop descent evaluation
(``descent_eval``). It flies its guided nominal through ``edl.harness`` and hands banks to it; the
harness never imports this package."""
