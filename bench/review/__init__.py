"""Reviewing logged legs: `bench report` (Table-11 summary and the error fit) and `bench view`
(a Rerun recording with a blueprint), over the GPS reference both use."""
