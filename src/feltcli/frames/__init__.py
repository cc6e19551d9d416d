"""Reading and cleaning camera frames: PyAV decoding with crop + resize in swscale (``video``) and the
fixed mask, ArUco tag inpainting and centre-crop geometry (``cleanup``)."""
