#include "io/torch_checkpoint.h"

#include <cstring>
#include <map>
#include <unordered_map>

#include "core/files.h"
#include "core/limits.h"
#include "format/zip.h"
#include "sage/error.h"

namespace sage::io {

namespace {

using Kind = TorchValue::Kind;

// Levels of nesting a pickle may build: Python's pickler stops at its recursion limit of 1000,
// and a state dict nests about 5 deep. A hostile file nesting 100,000 deep is refused early.
constexpr size_t kMaxPickleDepth = 1000;

TorchValuePtr make(Kind kind) {
  auto v = std::make_shared<TorchValue>();
  v->kind = kind;
  return v;
}

// torch.<Name>Storage -> element type (what the persistent id of a storage names).
bool storage_dtype(const std::string& name, at::ScalarType& dtype) {
  // clang-format off
  static const std::map<std::string, at::ScalarType> types = {
      {"torch.FloatStorage", at::kFloat},    {"torch.DoubleStorage", at::kDouble},
      {"torch.HalfStorage", at::kHalf},      {"torch.BFloat16Storage", at::kBFloat16},
      {"torch.LongStorage", at::kLong},      {"torch.IntStorage", at::kInt},
      {"torch.ShortStorage", at::kShort},    {"torch.CharStorage", at::kChar},
      {"torch.ByteStorage", at::kByte},      {"torch.BoolStorage", at::kBool},
      {"torch.ComplexFloatStorage", at::kComplexFloat}, {"torch.ComplexDoubleStorage", at::kComplexDouble},
      {"torch.UntypedStorage", at::kByte}};
  // clang-format on
  auto it = types.find(name);
  if (it == types.end()) return false;
  dtype = it->second;
  return true;
}

class Unpickler {
 public:
  Unpickler(const format::ZipReader& zip, std::string archive, std::string where)
      : zip_(zip), archive_(std::move(archive)), where_(std::move(where)) {}

  TorchValuePtr run(const std::string& pickle) {
    data_ = &pickle;
    pos_ = 0;
    while (true) {
      size_t at = pos_;
      uint8_t op = byte();
      if (op == '.') break;  // STOP
      step(op, at);
    }
    if (stack_.size() != 1 || !marks_.empty()) bad(pos_, "malformed pickle: unbalanced stack at STOP");
    return stack_.back();
  }

 private:
  [[noreturn]] void bad(size_t at, const std::string& what) const {
    fail(where_, what + " (data.pkl offset " + std::to_string(at) + ")");
  }

  const char* take(size_t n) {
    if (n > data_->size() - pos_) bad(pos_, "truncated pickle");
    const char* p = data_->data() + pos_;
    pos_ += n;
    return p;
  }
  uint8_t byte() { return static_cast<uint8_t>(*take(1)); }
  uint64_t le(size_t n) {
    const char* p = take(n);
    uint64_t v = 0;
    for (size_t i = 0; i < n; ++i) v |= uint64_t(uint8_t(p[i])) << (8 * i);
    return v;
  }
  std::string bytes(uint64_t n) {
    if (n > data_->size() - pos_) bad(pos_, "truncated pickle");
    return std::string(take(size_t(n)), size_t(n));
  }
  std::string line() {  // GLOBAL's newline-terminated module and name
    size_t end = data_->find('\n', pos_);
    if (end == std::string::npos) bad(pos_, "truncated pickle");
    std::string s = data_->substr(pos_, end - pos_);
    pos_ = end + 1;
    return s;
  }

  TorchValuePtr pop(size_t at) {
    if (stack_.empty() || (!marks_.empty() && stack_.size() <= marks_.back()))
      bad(at, "malformed pickle: stack underflow");
    auto v = stack_.back();
    stack_.pop_back();
    return v;
  }
  TorchValuePtr& top(size_t at) {
    if (stack_.empty()) bad(at, "malformed pickle: stack underflow");
    return stack_.back();
  }
  std::vector<TorchValuePtr> pop_to_mark(size_t at) {
    if (marks_.empty()) bad(at, "malformed pickle: no MARK");
    size_t m = marks_.back();
    marks_.pop_back();
    std::vector<TorchValuePtr> items(stack_.begin() + long(m), stack_.end());
    stack_.resize(m);
    return items;
  }
  // `parent` holds `child`: its depth grows to cover it, within kMaxPickleDepth. A container
  // filled after another one took it in leaves that one's depth short; nothing walks the tree
  // recursively (the destructor included), so this bound is for messages, not for the stack.
  void nest(TorchValue& parent, const TorchValuePtr& child, size_t at) const {
    if (!child) return;
    parent.depth = std::max(parent.depth, child->depth + 1);
    if (parent.depth > kMaxPickleDepth)
      bad(at, "pickle nests deeper than " + std::to_string(kMaxPickleDepth) +
                  " levels (Python's pickler writes no deeper)");
  }
  TorchValuePtr tuple(std::vector<TorchValuePtr> items, size_t at) {
    auto t = make(Kind::Tuple);
    for (const auto& x : items) nest(*t, x, at);
    t->items = std::move(items);
    return t;
  }
  void push_int(int64_t v) {
    auto x = make(Kind::Int);
    x->integer = v;
    stack_.push_back(x);
  }
  void push_string(std::string s) {
    auto x = make(Kind::String);
    x->text = std::move(s);
    stack_.push_back(x);
  }
  void memo_put(uint64_t index, size_t at) { memo_[index] = top(at); }
  void memo_get(uint64_t index, size_t at) {
    auto it = memo_.find(index);
    if (it == memo_.end()) bad(at, "malformed pickle: memo " + std::to_string(index) + " unset");
    stack_.push_back(it->second);
  }
  void set_items(TorchValue& dict, const std::vector<TorchValuePtr>& kv, size_t at) {
    if (dict.kind != Kind::Dict) bad(at, "SETITEM on a " + dict.describe());
    if (kv.size() % 2) bad(at, "malformed pickle: odd SETITEMS");
    for (size_t i = 0; i < kv.size(); i += 2) {
      nest(dict, kv[i], at);
      nest(dict, kv[i + 1], at);
      dict.entries.emplace_back(kv[i], kv[i + 1]);
    }
  }
  void append(TorchValue& list, std::vector<TorchValuePtr> items, size_t at) {
    if (list.kind != Kind::List) bad(at, "APPEND on a " + list.describe());
    for (auto& x : items) {
      nest(list, x, at);
      list.items.push_back(std::move(x));
    }
  }

  void step(uint8_t op, size_t at) {
    switch (op) {
      case 0x80: byte(); break;                          // PROTO
      case 0x95: le(8); break;                           // FRAME (framing only)
      case '(': marks_.push_back(stack_.size()); break;  // MARK
      case '0': pop(at); break;                          // POP
      case '1': pop_to_mark(at); break;                  // POP_MARK
      case '2': stack_.push_back(top(at)); break;        // DUP
      case 'N': stack_.push_back(make(Kind::None)); break;
      case 0x88:
      case 0x89: {  // NEWTRUE / NEWFALSE
        auto b = make(Kind::Bool);
        b->boolean = op == 0x88;
        stack_.push_back(b);
        break;
      }
      case 'J': push_int(int32_t(uint32_t(le(4)))); break;  // BININT
      case 'K': push_int(int64_t(le(1))); break;            // BININT1
      case 'M': push_int(int64_t(le(2))); break;            // BININT2
      case 0x8a:
      case 0x8b: {  // LONG1 / LONG4
        uint64_t n = op == 0x8a ? le(1) : le(4);
        if (n > 8) bad(at, "integer of " + std::to_string(n) + " bytes does not fit 64 bits");
        uint64_t v = n ? le(size_t(n)) : 0;
        if (n && n < 8 && (v >> (8 * n - 1)) & 1) v |= ~uint64_t(0) << (8 * n);  // sign-extend
        push_int(int64_t(v));
        break;
      }
      case 'G': {  // BINFLOAT (big-endian)
        const char* p = take(8);
        uint64_t bits = 0;
        for (int i = 0; i < 8; ++i) bits = (bits << 8) | uint8_t(p[i]);
        auto f = make(Kind::Float);
        std::memcpy(&f->real, &bits, 8);
        stack_.push_back(f);
        break;
      }
      case 'X': push_string(bytes(le(4))); break;                     // BINUNICODE
      case 0x8c: push_string(bytes(le(1))); break;                    // SHORT_BINUNICODE
      case 0x8d: push_string(bytes(le(8))); break;                    // BINUNICODE8
      case 'T': push_string(bytes(le(4))); break;                     // BINSTRING
      case 'U': push_string(bytes(le(1))); break;                     // SHORT_BINSTRING
      case 'B': push_string(bytes(le(4))); break;                     // BINBYTES
      case 'C': push_string(bytes(le(1))); break;                     // SHORT_BINBYTES
      case 0x8e: push_string(bytes(le(8))); break;                    // BINBYTES8
      case ')': stack_.push_back(tuple({}, at)); break;               // EMPTY_TUPLE
      case 't': stack_.push_back(tuple(pop_to_mark(at), at)); break;  // TUPLE
      case 0x85:
      case 0x86:
      case 0x87: {  // TUPLE1..3
        size_t n = size_t(op - 0x84);
        std::vector<TorchValuePtr> items(n);
        for (size_t i = n; i-- > 0;) items[i] = pop(at);
        stack_.push_back(tuple(std::move(items), at));
        break;
      }
      case ']': stack_.push_back(make(Kind::List)); break;  // EMPTY_LIST
      case 'l': {                                           // LIST
        auto l = make(Kind::List);
        append(*l, pop_to_mark(at), at);
        stack_.push_back(l);
        break;
      }
      case 'a': {  // APPEND
        auto x = pop(at);
        append(*top(at), {x}, at);
        break;
      }
      case 'e': {  // APPENDS
        auto xs = pop_to_mark(at);
        append(*top(at), std::move(xs), at);
        break;
      }
      case '}': stack_.push_back(make(Kind::Dict)); break;  // EMPTY_DICT
      case 'd': {                                           // DICT
        auto d = make(Kind::Dict);
        set_items(*d, pop_to_mark(at), at);
        stack_.push_back(d);
        break;
      }
      case 's': {  // SETITEM
        auto v = pop(at);
        auto k = pop(at);
        set_items(*top(at), {k, v}, at);
        break;
      }
      case 'u': {
        auto kv = pop_to_mark(at);
        set_items(*top(at), kv, at);
        break;
      }                                              // SETITEMS
      case 'q': memo_put(le(1), at); break;          // BINPUT
      case 'r': memo_put(le(4), at); break;          // LONG_BINPUT
      case 0x94: memo_put(memo_.size(), at); break;  // MEMOIZE
      case 'h': memo_get(le(1), at); break;          // BINGET
      case 'j': memo_get(le(4), at); break;          // LONG_BINGET
      case 'c': {                                    // GLOBAL
        std::string module = line();
        std::string name = line();
        push_global(module + "." + name);
        break;
      }
      case 0x93: {  // STACK_GLOBAL
        auto name = pop(at);
        auto module = pop(at);
        if (module->kind != Kind::String || name->kind != Kind::String)
          bad(at, "malformed pickle: STACK_GLOBAL needs two strings");
        push_global(module->text + "." + name->text);
        break;
      }
      case 'R': {  // REDUCE
        auto args = pop(at);
        auto callable = pop(at);
        stack_.push_back(call(*callable, args, at));
        break;
      }
      case 0x81: {  // NEWOBJ
        auto args = pop(at);
        auto cls = pop(at);
        stack_.push_back(call(*cls, args, at));
        break;
      }
      case 'b': {  // BUILD
        auto state = pop(at);
        nest(*top(at), state, at);
        top(at)->state = state;
        break;
      }
      case 'Q': stack_.push_back(persistent(pop(at), at)); break;  // BINPERSID
      default: {
        char hex[8];
        std::snprintf(hex, sizeof hex, "0x%02x", op);
        bad(at, std::string("unsupported pickle opcode ") + hex);
      }
    }
  }

  void push_global(const std::string& name) {
    auto g = make(Kind::Global);
    g->text = name;
    stack_.push_back(g);
  }

  static const TorchValue& arg(const TorchValue& args, size_t i) { return *args.items[i]; }

  // What calling `callable(*args)` builds; classes and functions we do not model stay opaque.
  TorchValuePtr call(const TorchValue& callable, const TorchValuePtr& args, size_t at) {
    if (args->kind != Kind::Tuple) bad(at, "malformed pickle: call arguments are a " + args->describe());
    const std::string& name = callable.text;
    if (callable.kind == Kind::Global) {
      if (name == "collections.OrderedDict" || name == "builtins.dict") {
        auto d = make(Kind::Dict);
        if (!args->items.empty()) {
          if (args->items[0]->kind != Kind::List) bad(at, name + " from a " + args->items[0]->describe());
          for (auto& pair : args->items[0]->items) {
            if (pair->kind != Kind::Tuple || pair->items.size() != 2) bad(at, name + " item not a pair");
            set_items(*d, pair->items, at);
          }
        }
        return d;
      }
      if (name == "torch._utils._rebuild_tensor_v2" || name == "torch._utils._rebuild_tensor")
        return rebuild_tensor(*args, at);
      if (name == "torch._utils._rebuild_parameter" || name == "torch._utils._rebuild_parameter_with_state") {
        if (args->items.empty() || args->items[0]->kind != Kind::Tensor) bad(at, name + " without a tensor");
        return args->items[0];
      }
      if (name == "torch._tensor._rebuild_from_type_v2") {  // tensor subclasses: keep the tensor
        if (args->items.size() < 3 || args->items[2]->kind != Kind::Tuple) bad(at, name + " arguments");
        return call(*args->items[0], args->items[2], at);
      }
    }
    auto obj = make(Kind::Object);
    obj->text = callable.kind == Kind::Global ? name : "<" + callable.describe() + ">";
    nest(*obj, args, at);
    obj->items = args->items;
    return obj;
  }

  TorchValuePtr rebuild_tensor(const TorchValue& args, size_t at) {
    if (args.items.size() < 4 || arg(args, 0).kind != Kind::Storage || arg(args, 1).kind != Kind::Int ||
        arg(args, 2).kind != Kind::Tuple || arg(args, 3).kind != Kind::Tuple)
      bad(at, "cannot rebuild a tensor: expected (storage, offset, size, stride, ...)");
    const at::Tensor& storage = arg(args, 0).tensor;
    int64_t offset = arg(args, 1).integer;
    std::vector<int64_t> size, stride;
    for (auto& s : arg(args, 2).items) {
      if (s->kind != Kind::Int || s->integer < 0) bad(at, "cannot rebuild a tensor: bad size");
      size.push_back(s->integer);
    }
    for (auto& s : arg(args, 3).items) {
      if (s->kind != Kind::Int || s->integer < 0) bad(at, "cannot rebuild a tensor: bad stride");
      stride.push_back(s->integer);
    }
    if (size.size() != stride.size()) bad(at, "cannot rebuild a tensor: size and stride differ in rank");
    auto t = make(Kind::Tensor);
    // A view of stride 0 may hold more elements than its storage, but a real one no more than a
    // storage may (a zip entry's limit); past it numel overflows. Such a tensor stays unbuilt, for
    // as_state_dict to name by its key, so an extra nobody loads never stops a load.
    uint64_t elements = 1;
    for (int64_t n : size) {
      if (n > 1 && elements > kMaxZipEntryBytes / uint64_t(n)) {
        t->text = "tensor of size " + c10::str(at::IntArrayRef(size)) + " has more than " +
                  std::to_string(kMaxZipEntryBytes) + " elements (the most a checkpoint's storage holds)";
        return t;
      }
      elements *= uint64_t(std::max<int64_t>(n, 1));
    }
    // The view must lie inside its storage (a corrupt file must not read out of bounds).
    int64_t numel = storage.numel(), last = offset;
    bool empty = false;
    for (size_t i = 0; i < size.size(); ++i) {
      int64_t span = size[i] - 1;
      if (size[i] == 0)
        empty = true;
      else if (span > 0 && stride[i] > numel / span)
        last = numel;  // too far, without overflow
      else
        last += span * stride[i];
    }
    if (offset < 0 || (!empty && (offset >= numel || last >= numel)))
      bad(at, "tensor of size " + c10::str(at::IntArrayRef(size)) + " at offset " + std::to_string(offset) +
                  " lies outside its storage of " + std::to_string(numel) + " elements");
    t->tensor = empty ? at::empty(size, storage.options()) : storage.as_strided(size, stride, offset);
    return t;
  }

  // ('storage', torch.<Type>Storage, key, location, numel) -> the storage in data/<key>.
  TorchValuePtr persistent(const TorchValuePtr& pid, size_t at) {
    const auto& p = pid->items;
    if (pid->kind != Kind::Tuple || p.size() < 5 || p[0]->kind != Kind::String || p[0]->text != "storage" ||
        p[1]->kind != Kind::Global || p[2]->kind != Kind::String || p[4]->kind != Kind::Int)
      bad(at, "unsupported persistent id " + pid->describe());
    at::ScalarType dtype;
    if (!storage_dtype(p[1]->text, dtype)) bad(at, "unsupported storage type " + p[1]->text);
    const std::string& key = p[2]->text;
    auto it = storages_.find(key);
    if (it != storages_.end()) {
      if (it->second->tensor.scalar_type() != dtype)
        bad(at, "storage " + key + " is used with two element types");
      return it->second;
    }
    std::string entry = archive_ + "data/" + key;
    if (!zip_.contains(entry)) fail(where_, "missing storage entry " + entry);
    auto data = std::make_shared<std::string>(zip_.read(entry));
    int64_t numel = p[4]->integer;
    size_t element = c10::elementSize(dtype);
    if (numel < 0 || uint64_t(numel) > data->size() / element || data->size() != size_t(numel) * element)
      fail(where_, "storage " + entry + " holds " + std::to_string(data->size()) + " bytes, expected " +
                       std::to_string(numel) + " elements of " + std::to_string(element) + " bytes");
    auto s = make(Kind::Storage);
    if (numel == 0) {
      s->tensor = at::empty({0}, at::TensorOptions().dtype(dtype));
    } else {
      // Shares the inflated bytes instead of copying them (checkpoints reach hundreds of MB).
      void* raw = data->data();
      s->tensor = at::from_blob(
          raw, {numel}, [data](void*) {}, at::TensorOptions().dtype(dtype));
    }
    storages_[key] = s;
    return s;
  }

  const format::ZipReader& zip_;
  std::string archive_, where_;
  const std::string* data_ = nullptr;
  size_t pos_ = 0;
  std::vector<TorchValuePtr> stack_;
  std::vector<size_t> marks_;
  std::unordered_map<uint64_t, TorchValuePtr> memo_;
  std::unordered_map<std::string, TorchValuePtr> storages_;
};

}  // namespace

TorchValue::~TorchValue() {
  std::vector<TorchValuePtr> pending;
  auto take_children = [&pending](TorchValue& v) {
    for (auto& x : v.items) pending.push_back(std::move(x));
    for (auto& [k, x] : v.entries) {
      pending.push_back(std::move(k));
      pending.push_back(std::move(x));
    }
    pending.push_back(std::move(v.state));
    v.items.clear();
    v.entries.clear();
  };
  take_children(*this);
  while (!pending.empty()) {
    TorchValuePtr v = std::move(pending.back());
    pending.pop_back();
    // The last owner empties it before it goes, so its own destructor has nothing to free.
    if (v && v.use_count() == 1) take_children(*v);
  }
}

const TorchValue* TorchValue::find(const std::string& key) const {
  if (kind != Kind::Dict) return nullptr;
  for (const auto& [k, v] : entries)
    if (k->kind == Kind::String && k->text == key) return v.get();
  return nullptr;
}

std::string TorchValue::describe() const {
  switch (kind) {
    case Kind::None: return "None";
    case Kind::Bool: return boolean ? "bool True" : "bool False";
    case Kind::Int: return "int " + std::to_string(integer);
    case Kind::Float: return "float " + std::to_string(real);
    case Kind::String: return "string '" + (text.size() > 40 ? text.substr(0, 40) + "..." : text) + "'";
    case Kind::Tuple: return "tuple (" + std::to_string(items.size()) + " items)";
    case Kind::List: return "list (" + std::to_string(items.size()) + " items)";
    case Kind::Dict: return "dict (" + std::to_string(entries.size()) + " entries)";
    case Kind::Tensor:
      if (!tensor.defined()) return "tensor not built (" + text + ")";
      return std::string("tensor ") + c10::toString(tensor.scalar_type()) + " " + c10::str(tensor.sizes());
    case Kind::Storage: return std::string("storage ") + c10::toString(tensor.scalar_type());
    case Kind::Global: return "class " + text;
    case Kind::Object: return "object " + text;
  }
  return "value";
}

TorchValuePtr parse_torch_checkpoint(std::string bytes, const std::string& where) {
  // Pre-1.6 torch.save wrote raw pickles starting with a pickled magic number.
  if (bytes.size() >= 2 && uint8_t(bytes[0]) == 0x80 && uint8_t(bytes[1]) == 0x02)
    fail(where, "legacy (pre-1.6) torch.save format is not supported; re-save it with a recent PyTorch");
  if (bytes.size() < 4 || bytes.compare(0, 4, "PK\x03\x04") != 0)
    fail(where, "not a PyTorch checkpoint (expected a torch.save zip archive)");
  format::ZipReader zip(std::move(bytes), where);
  // The archive folder is named after the file it was first saved as; find it via data.pkl.
  std::string archive;
  bool found = false;
  for (const auto& name : zip.names()) {
    size_t slash = name.find('/');
    if (slash != std::string::npos && name.compare(slash, std::string::npos, "/data.pkl") == 0) {
      archive = name.substr(0, slash + 1);
      found = true;
      break;
    }
  }
  if (!found) fail(where, "not a PyTorch checkpoint (zip archive without <archive>/data.pkl)");
  if (zip.contains(archive + "byteorder")) {
    std::string order = zip.read(archive + "byteorder");
    if (order != "little") fail(where, "byte order '" + order + "' is not supported (only little-endian)");
  }
  Unpickler unpickler(zip, archive, where);
  std::string pickle = zip.read(archive + "data.pkl");
  return unpickler.run(pickle);
}

TorchValuePtr load_torch_checkpoint(const std::string& path) {
  return parse_torch_checkpoint(read_file(path), path);
}

StateDict as_state_dict(const TorchValue& value, const std::string& where) {
  if (value.kind != Kind::Dict)
    fail(where, "expected a state dict (a dict of tensors), got " + value.describe());
  StateDict out;
  out.reserve(value.entries.size());
  for (const auto& [k, v] : value.entries) {
    if (k->kind != Kind::String) fail(where, "state dict key is a " + k->describe() + ", expected a string");
    if (v->kind != Kind::Tensor) fail(where + "[" + k->text + "]", "expected a tensor, got " + v->describe());
    if (!v->tensor.defined()) fail(where + "[" + k->text + "]", v->text);
    out.emplace_back(k->text, v->tensor);
  }
  return out;
}

StateDict find_state_dict(const TorchValue& root, const std::string& where,
                          const std::vector<std::string>& keys) {
  if (root.kind != Kind::Dict)
    fail(where, "expected a state dict or a dict holding one, got " + root.describe());
  bool all_tensors = true;
  for (const auto& entry : root.entries) all_tensors = all_tensors && entry.second->kind == Kind::Tensor;
  if (all_tensors) return as_state_dict(root, where);
  for (const auto& key : keys)
    if (const TorchValue* v = root.find(key)) return as_state_dict(*v, where + "[" + key + "]");
  std::string wanted, present;
  for (const auto& key : keys) wanted += (wanted.empty() ? "'" : ", '") + key + "'";
  for (const auto& entry : root.entries)
    present += (present.empty() ? "" : ", ") +
               (entry.first->kind == Kind::String ? "'" + entry.first->text + "'" : entry.first->describe());
  fail(where, "no state dict: expected a dict of tensors or one holding " + wanted + "; keys are " +
                  (present.empty() ? "none" : present));
}

}  // namespace sage::io
