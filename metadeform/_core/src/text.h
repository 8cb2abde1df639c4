// The loops over every byte of a whitespace-separated text (xyz, OBJ, ASCII PLY and PCD, as
// metadeform.io._text handles them): locating the tokens (runs of bytes that are not ASCII
// whitespace) and their lines, parsing tokens as numbers, and splicing replacement texts over some
// tokens. Offsets are byte offsets into the buffer.
#pragma once
#include <locale.h>
#include <stdlib.h>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <system_error>
#include <type_traits>
#include <vector>

namespace md {

// Token spans of a buffer: buf[starts[i], ends[i]) is token i, on line line[i] (0-based; a line
// ends at a '\n', and a last line without one counts); per_line[l] tokens on line l.
struct TextTokens {
    std::vector<int64_t> starts, ends, line, per_line;
    int64_t n_lines = 0;
};

inline bool is_space(uint8_t c) { return c == ' ' || (c >= 9 && c <= 13); }

inline TextTokens tokenize(const uint8_t* buf, int64_t n) {
    TextTokens t;
    int64_t lines = 0;
    for (int64_t i = 0; i < n; ++i) lines += buf[i] == '\n';
    t.n_lines = lines + (n > 0 && buf[n - 1] != '\n' ? 1 : 0);
    t.per_line.assign(size_t(t.n_lines), 0);
    const size_t guess = size_t(n / 8 + 16);
    t.starts.reserve(guess);
    t.ends.reserve(guess);
    t.line.reserve(guess);
    int64_t l = 0, i = 0;
    while (i < n) {
        const uint8_t c = buf[i];
        if (is_space(c)) {
            l += c == '\n';
            ++i;
            continue;
        }
        const int64_t s = i;
        while (i < n && !is_space(buf[i])) ++i;
        t.starts.push_back(s);
        t.ends.push_back(i);
        t.line.push_back(l);
        ++t.per_line[size_t(l)];
    }
    return t;
}

// Parses token i, buf[starts[i], ends[i]), as a number into out[i], for i < k, as C's strtod and
// numpy's text parsing read one: an optional sign; decimal digits with an optional point and an
// optional exponent, or inf, infinity, nan, nan(...) in any case; correctly rounded (std::from_chars),
// beyond float64's range +-inf or +-0 (strtod's values). Integer types (int64, uint64): an optional
// sign and decimal digits, in range. Returns the index of the first token that is not such a
// number (out is then partly written), or -1.
template <class T>
int64_t parse_numbers(const uint8_t* buf, int64_t n, const int64_t* starts, const int64_t* ends, int64_t k, T* out) {
    for (int64_t i = 0; i < k; ++i) {
        if (starts[i] < 0 || ends[i] > n || starts[i] >= ends[i]) return i;
        const char* p = reinterpret_cast<const char*>(buf) + starts[i];
        const char* const e = reinterpret_cast<const char*>(buf) + ends[i];
        if (*p == '+') {  // std::from_chars takes '-' only
            ++p;
            if (p == e || *p == '-' || *p == '+') return i;
        }
        T v{};
        const auto r = std::from_chars(p, e, v);
        if (r.ptr != e) return i;
        if (r.ec == std::errc::result_out_of_range) {
            if constexpr (!std::is_floating_point_v<T>) return i;
            // overflow to +-inf, underflow to +-0, as strtod gives them (in the C locale, whatever
            // the process's LC_NUMERIC: its decimal point is '.')
            static const locale_t c_locale = newlocale(LC_ALL_MASK, "C", locale_t(0));
            v = strtod_l(std::string(p, e).c_str(), nullptr, c_locale);
        } else if (r.ec != std::errc()) {
            return i;
        }
        out[i] = v;
    }
    return -1;
}

// The widest text format_repr writes: a sign, 17 digits, a point and "e-308".
constexpr int kReprWidth = 24;

// out[kReprWidth i, kReprWidth (i + 1)) = the shortest digits that read back to the same value of
// T (std::to_chars), NUL-padded, laid out as Python's repr lays out a float: positional for
// decimal exponents -4 to 15 (with ".0" where there is no fraction), else d.ddde+XX; nan, inf. For
// T = double this is repr itself.
template <class T>
void format_repr(const T* v, int64_t n, char* out) {
    for (int64_t i = 0; i < n; ++i) {
        char* o = out + kReprWidth * i;
        std::memset(o, 0, kReprWidth);
        const T x = v[i];
        if (std::isnan(x)) {
            std::memcpy(o, "nan", 3);
            continue;
        }
        if (std::isinf(x)) {
            std::memcpy(o, x < 0 ? "-inf" : "inf", x < 0 ? 4 : 3);
            continue;
        }
        char sci[32];
        const auto r = std::to_chars(sci, sci + sizeof sci, x, std::chars_format::scientific);
        // sci: [-]d[.ddd]e(+|-)XX
        const char* p = sci;
        char* w = o;
        if (*p == '-') *w++ = *p++;
        char digits[20];
        int nd = 0;
        for (; *p != 'e'; ++p)
            if (*p != '.') digits[nd++] = *p;
        int exp = 0;
        std::from_chars(p + 1 + (p[1] == '+'), r.ptr, exp);
        if (exp < -4 || exp >= 16) {  // to_chars' scientific text is repr's
            std::memcpy(o, sci, size_t(r.ptr - sci));
            continue;
        }
        if (exp < 0) {
            *w++ = '0';
            *w++ = '.';
            for (int k = 0; k < -exp - 1; ++k) *w++ = '0';
            std::memcpy(w, digits, size_t(nd));
            continue;
        }
        for (int k = 0; k <= exp; ++k) *w++ = k < nd ? digits[k] : '0';
        *w++ = '.';
        if (nd > exp + 1) std::memcpy(w, digits + exp + 1, size_t(nd - exp - 1));
        else *w = '0';
    }
}

// out = buf with buf[starts[i], ends[i]) replaced by data[offs[i], offs[i] + lens[i]) (offs: the
// running sum of lens); the spans sorted and disjoint. out must hold n - sum(ends - starts) +
// sum(lens) bytes. Throws std::invalid_argument for spans out of order or out of range.
inline void splice_into(uint8_t* out, int64_t n_out, const uint8_t* buf, int64_t n, const int64_t* starts,
                        const int64_t* ends, int64_t k, const uint8_t* data, int64_t n_data, const int64_t* lens) {
    int64_t need = n, used = 0, prev = 0;
    for (int64_t i = 0; i < k; ++i) {
        if (starts[i] < prev || ends[i] < starts[i] || ends[i] > n || lens[i] < 0)
            throw std::invalid_argument("splice: spans must be sorted, disjoint and inside the buffer");
        need += lens[i] - (ends[i] - starts[i]);
        used += lens[i];
        prev = ends[i];
    }
    if (need != n_out || used != n_data) throw std::invalid_argument("splice: output or text sizes do not add up");
    int64_t src = 0, dst = 0, d = 0;
    for (int64_t i = 0; i < k; ++i) {
        const int64_t keep = starts[i] - src;
        std::memcpy(out + dst, buf + src, size_t(keep));
        dst += keep;
        std::memcpy(out + dst, data + d, size_t(lens[i]));
        dst += lens[i];
        d += lens[i];
        src = ends[i];
    }
    std::memcpy(out + dst, buf + src, size_t(n - src));
}

}  // namespace md
