# The working resolution [H, W] every dataset is read at unless its config or data.image_size says otherwise: the
# paper's 320x240, transdiff.data.sample.DEFAULT_IMAGE_SIZE (the Python API's default), stated here so that every
# run records it. The data configs take it in their defaults list.
image_size: [240, 320]
