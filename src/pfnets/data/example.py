"""``tf.train.Example`` on the ``protobuf`` package, without TensorFlow.

The schema, declared here through protobuf's descriptor API::

    message BytesList { repeated bytes value = 1; }
    message FloatList { repeated float value = 1 [packed = true]; }
    message Int64List { repeated int64 value = 1 [packed = true]; }
    message Feature { oneof kind { BytesList bytes_list = 1; FloatList float_list = 2;
                                   Int64List int64_list = 3; } }
    message Features { repeated Entry feature = 1;
                       message Entry { optional bytes key = 1; optional Feature value = 2; } }
    message Example { optional Features features = 1; }

TensorFlow's ``feature.proto`` declares ``Features.feature`` as
``map<string, Feature>``; on the wire a map *is* such a repeated entry message,
so the bytes read and written are the same. The repeated form is declared
instead because it keeps the order the entries are written in (a map's
"deterministic" order in protobuf's upb runtime puts a name after the longer
names it is a prefix of, so equal features would not serialize sorted) and
because it keeps an empty name's key on the wire, as TensorFlow writes map
entries; the key is bytes here so that a name that is not UTF-8 gets a clear
error. The messages live in a private descriptor pool, so a process that also
imports TensorFlow (whose pool holds ``tensorflow.Example``) sees no clash.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pfnets.errors import ConfigError, DatasetError, InputTypeError

__all__ = ["Example", "FeatureValue", "missing_extra", "decode_example", "encode_example"]


def missing_extra(package: str) -> ConfigError:
    """The error for a missing package of the ``tfrecord`` extra."""
    return ConfigError(f"TFRecord files need the {package} package: pip install 'pfnets[tfrecord]'")


try:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from google.protobuf.message import DecodeError
except ImportError:
    raise missing_extra("protobuf") from None

#: A decoded feature: a bytes_list as a list of bytes, a float_list as float32 (n,), an
#: int64_list as int64 (n,).
FeatureValue = list[bytes] | np.ndarray

_F = descriptor_pb2.FieldDescriptorProto


def _example_class() -> Any:
    """The Example message class, built from the schema above."""
    file = descriptor_pb2.FileDescriptorProto(
        name="pfnets/example.proto", package="tensorflow", syntax="proto2"
    )

    def message(parent: Any, name: str, *fields: tuple[str, int, int, int, str]) -> Any:
        msg = parent.add(name=name)
        for field_name, number, label, kind, type_name in fields:
            field = msg.field.add(name=field_name, number=number, label=label, type=kind)
            if type_name:  # set only for message fields: a scalar with one is invalid
                field.type_name = type_name
        return msg

    top, rep, opt = file.message_type, _F.LABEL_REPEATED, _F.LABEL_OPTIONAL
    message(top, "BytesList", ("value", 1, rep, _F.TYPE_BYTES, ""))
    for name, kind in (("FloatList", _F.TYPE_FLOAT), ("Int64List", _F.TYPE_INT64)):
        message(top, name, ("value", 1, rep, kind, "")).field[0].options.packed = True
    feature = message(
        top,
        "Feature",
        ("bytes_list", 1, opt, _F.TYPE_MESSAGE, ".tensorflow.BytesList"),
        ("float_list", 2, opt, _F.TYPE_MESSAGE, ".tensorflow.FloatList"),
        ("int64_list", 3, opt, _F.TYPE_MESSAGE, ".tensorflow.Int64List"),
    )
    feature.oneof_decl.add(name="kind")
    for f in feature.field:
        f.oneof_index = 0
    features = message(
        top, "Features", ("feature", 1, rep, _F.TYPE_MESSAGE, ".tensorflow.Features.Entry")
    )
    message(
        features.nested_type,
        "Entry",
        ("key", 1, opt, _F.TYPE_BYTES, ""),
        ("value", 2, opt, _F.TYPE_MESSAGE, ".tensorflow.Feature"),
    )
    message(top, "Example", ("features", 1, opt, _F.TYPE_MESSAGE, ".tensorflow.Features"))
    pool = descriptor_pool.DescriptorPool()
    pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("tensorflow.Example"))


#: The ``tf.train.Example`` message class (``Example.FromString``, ``SerializeToString``).
Example = _example_class()


def _value(feature: Any) -> FeatureValue:
    kind = feature.WhichOneof("kind")
    if kind == "float_list":
        return np.array(feature.float_list.value, np.float32)
    if kind == "int64_list":
        return np.array(feature.int64_list.value, np.int64)
    # a bytes_list, or a Feature with no kind set: no values
    return list(feature.bytes_list.value)


def decode_example(data: bytes | memoryview) -> dict[str, FeatureValue]:
    """The features of a serialized ``tf.train.Example``, by name.

    Raises:
        DatasetError: the bytes are not a well-formed Example (the caller adds the file).
    """
    try:
        example = Example.FromString(bytes(data))
        # a name given twice: the last entry wins, as for TensorFlow's map
        return {e.key.decode("utf-8"): _value(e.value) for e in example.features.feature}
    except DecodeError as e:
        raise DatasetError(f"not a tf.train.Example ({e})") from None
    except UnicodeDecodeError:
        raise DatasetError("not a tf.train.Example (a feature name that is not UTF-8)") from None


def _fill(feature: Any, name: str, value: Any) -> None:
    if isinstance(value, bytes | bytearray):
        value = [value]
    if isinstance(value, np.ndarray) and value.dtype.kind == "f":
        feature.float_list.SetInParent()
        feature.float_list.value.extend(value.reshape(-1).astype(np.float32).tolist())
    elif isinstance(value, np.ndarray) and value.dtype.kind in "iub":
        # astype wraps unsigned values >= 2**63 to two's complement, as int64 stores them
        feature.int64_list.SetInParent()
        feature.int64_list.value.extend(value.reshape(-1).astype(np.int64).tolist())
    elif isinstance(value, Sequence) and all(isinstance(v, bytes | bytearray) for v in value):
        feature.bytes_list.SetInParent()
        feature.bytes_list.value.extend(bytes(v) for v in value)
    else:
        raise InputTypeError(
            f"feature {name!r}: expected bytes, a sequence of bytes or a numeric numpy array, "
            f"got {type(value).__name__}"
        )


def encode_example(features: Mapping[str, Any]) -> bytes:
    """A serialized ``tf.train.Example`` of ``features`` (name -> bytes or a sequence of bytes:
    a bytes_list; a float numpy array: a packed float_list; an integer one: a packed
    int64_list). Names are written sorted, so equal features give equal bytes."""
    example = Example()
    example.features.SetInParent()  # written even without features, as TensorFlow does
    for name in sorted(features):
        entry = example.features.feature.add(key=name.encode("utf-8"))
        _fill(entry.value, name, features[name])
    return example.SerializeToString()
