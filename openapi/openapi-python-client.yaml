# Config of openapi-python-client (0.29) for openapi/openapi.json:
#   openapi-python-client generate --path openapi/openapi.json --config openapi/openapi-python-client.yaml
# The generator reads bodies and answers only as JSON, multipart, form or
# application/octet-stream; these two binary media types of the contract are read as the
# latter (the generated client still sends and asks for the real type; openapi-python-client
# docs, "content_type_overrides"). Without this file it warns, leaves out the PNG answers and
# skips POST .../regions/npy; every module imports either way.
content_type_overrides:
  application/x-npy: application/octet-stream
  image/png: application/octet-stream
