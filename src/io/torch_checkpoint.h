#pragma once
// Reads files written by PyTorch's torch.save (the zip format of PyTorch >= 1.6) without Python:
// `<archive>/data.pkl` is unpickled (the protocol-2 subset torch.save emits) into a small value
// tree, and tensors are rebuilt from the `<archive>/data/<key>` storages, views sharing storage as
// in Python. Exists because LibTorch's torch::pickle_load rejects ordinary state dicts (it cannot
// rebuild the OrderedDict `_metadata` attribute). Classes it does not know become opaque objects,
// so optimizer state or other extras never stop a state dict from loading.
#include <ATen/ATen.h>

#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace sage::io {

struct TorchValue;
using TorchValuePtr = std::shared_ptr<TorchValue>;

struct TorchValue {
  enum class Kind { None, Bool, Int, Float, String, Tuple, List, Dict, Tensor, Storage, Global, Object };
  Kind kind = Kind::None;
  bool boolean = false;
  int64_t integer = 0;
  double real = 0;
  std::string text;                  // String: the text; Global/Object: "module.name"
  std::vector<TorchValuePtr> items;  // Tuple, List; Object: its constructor arguments
  std::vector<std::pair<TorchValuePtr, TorchValuePtr>> entries;  // Dict, in insertion order
  TorchValuePtr state;  // what BUILD set (e.g. OrderedDict `_metadata`), or null
  at::Tensor tensor;    // Tensor; Storage: the flat storage; undefined for a tensor that
                        // cannot be built, whose `text` says why (as_state_dict fails with it)
  size_t depth = 1;     // levels of values in and below this one, as the unpickler built it

  TorchValue() = default;
  TorchValue(const TorchValue&) = delete;
  TorchValue& operator=(const TorchValue&) = delete;
  // Frees the values below iteratively: a deep tree must not overflow the stack.
  ~TorchValue();

  bool is_dict() const { return kind == Kind::Dict; }
  // The entry of a dict whose key is the string `key`, or null (also for non-dicts).
  const TorchValue* find(const std::string& key) const;
  // Short description for messages: "dict (3 entries)", "tensor float32 (2, 3)", "int 5"...
  std::string describe() const;
};

// Loads a torch.save file (gzip-wrapped files too). Fails with "<path>: ..." on a missing file,
// a file that is no torch.save zip (legacy pre-1.6 files are named as such), a truncated or
// corrupt archive, unsupported pickle opcodes or storage types, and tensors outside their storage.
TorchValuePtr load_torch_checkpoint(const std::string& path);
// Same, from the file's bytes; `where` names them in errors.
TorchValuePtr parse_torch_checkpoint(std::string bytes, const std::string& where);

// A state dict: tensor names in the file's order.
using StateDict = std::vector<std::pair<std::string, at::Tensor>>;

// `value` must be a dict of string keys to tensors; otherwise fails naming `where` and the key.
StateDict as_state_dict(const TorchValue& value, const std::string& where);
// The state dict stored in a checkpoint: `root` itself when it is a dict whose values are all
// tensors, otherwise the first of `keys` that `root` holds (error listing root's keys if none).
StateDict find_state_dict(const TorchValue& root, const std::string& where,
                          const std::vector<std::string>& keys = {"state_dict"});

}  // namespace sage::io
