"""Schemathesis hooks: send generated bodies of the glTF media types as raw bytes."""

import schemathesis


@schemathesis.serializer("model/gltf-binary", "model/gltf+json")
def gltf(ctx, value):
    if isinstance(value, (bytes, bytearray)):
        return bytes(value)
    return str(value).encode("utf-8", "surrogatepass")
