/* traction: the run log's rows formatted in C (in the loop's spare time, or on the log's
 * writer thread without the GIL: traction/runlog/rowfmt.py).
 *
 * The C twin of traction.runlog.folder._row_fields joined as run.csv writes it: each
 * value as Python writes it (a float as repr() does: the shortest decimal that reads back
 * to the same double, in repr's layout; an integer in decimal), the fields joined by
 * commas, then the CRC-32 (zlib's) of the fields joined by the unit separator (0x1f), in 8
 * hex digits, and CRLF. Held byte for byte to the Python formatting by
 * tests/io/test_rowfmt.py.
 *
 * Shortest digits, in the common range (1e-6 <= x < 2^52, not a power of two): exactly,
 * in 128-bit integers (shortest_exact, below). Elsewhere: the correctly rounded p-digit
 * decimal (glibc's printf is exact), read back with strtod (correctly rounded). For a
 * normal double, a decimal of 15 digits or fewer that reads back is unique and is the
 * nearest 15-digit one (the double is within 1.2e-16 of it, its 15-digit neighbours 1e-15
 * away), so "%.14e" with its trailing zeros dropped is the shortest whenever it reads back.
 * At 16 digits the nearest is tried, then (at a power of two, where the rounding interval
 * is lopsided) its neighbour on the other side of x; 17 digits always read back. A
 * subnormal (fewer bits) is searched from 1 digit up.
 */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static uint32_t crc_table[256];

void traction_rowfmt_init(void) {
    for (uint32_t n = 0; n < 256; n++) {
        uint32_t c = n;
        for (int k = 0; k < 8; k++) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        crc_table[n] = c;
    }
}

static uint32_t crc_update(uint32_t c, const char *p, size_t n) {
    for (size_t i = 0; i < n; i++) c = crc_table[(c ^ (unsigned char)p[i]) & 0xffu] ^ (c >> 8);
    return c;
}

/* "d.ddde[+-]XX" (printf's %.*e) -> its digits (no dot) and the decimal point's position */
static int split_e(const char *s, char *digits, int *decpt) {
    int n = 0;
    for (; *s && *s != 'e'; s++)
        if (*s >= '0' && *s <= '9') digits[n++] = *s;
    digits[n] = 0;
    *decpt = atoi(s + 1) + 1;
    return n;
}

static int join_e(char *buf, const char *digits, int n, int decpt) {
    int k = 0;
    buf[k++] = digits[0];
    if (n > 1) {
        buf[k++] = '.';
        memcpy(buf + k, digits + 1, (size_t)(n - 1));
        k += n - 1;
    }
    return k + sprintf(buf + k, "e%d", decpt - 1);
}

/* the p-digit decimal in the direction `up` from `digits` (n == p digits), as text */
static int neighbour(const char *digits, int n, int decpt, int up, char *out_digits,
                     int *out_decpt) {
    char d[24];
    memcpy(d, digits, (size_t)n);
    int i = n - 1;
    if (up) {
        while (i >= 0 && d[i] == '9') d[i--] = '0';
        if (i < 0) { /* 99..9 -> 100..0, one more place */
            d[0] = '1';
            for (int j = 1; j < n; j++) d[j] = '0';
            decpt++;
        } else
            d[i]++;
    } else {
        while (i >= 0 && d[i] == '0') d[i--] = '9';
        if (i < 0) return 0; /* not reached for x > 0 */
        d[i]--;
        if (d[0] == '0') { /* 100..0 -> 099..9: n digits of 9, one place less */
            for (int j = 0; j < n; j++) d[j] = '9';
            decpt--;
        }
    }
    memcpy(out_digits, d, (size_t)n);
    out_digits[n] = 0;
    *out_decpt = decpt;
    return n;
}

/* does some p-digit decimal read back to x? its digits (n) and decimal point if so */
static int try_digits(double x, int p, int lopsided, char *digits, int *decpt) {
    char buf[48], nd[24];
    int ndp;
    snprintf(buf, sizeof buf, "%.*e", p - 1, x);
    double back = strtod(buf, NULL);
    int n = split_e(buf, digits, decpt);
    if (back == x) return n;
    if (!lopsided) return 0;
    if (!neighbour(digits, n, *decpt, back < x, nd, &ndp)) return 0;
    join_e(buf, nd, n, ndp);
    if (strtod(buf, NULL) != x) return 0;
    memcpy(digits, nd, (size_t)n + 1);
    *decpt = ndp;
    return n;
}

/* The common range (1e-6 <= x < 2^52, not a power of two) exactly in integers: x = m 2^e,
 * V = x 10^k with k = 16 - E (E the decimal exponent of x), so V has 17 integer digits and
 * m 10^k < 2^127 fits 128 bits. The rounding interval (strtod reads a decimal there back to
 * x) is (2m-1) 10^k / 2^(s+1) .. (2m+1) 10^k / 2^(s+1), s = -e, its ends included when m is
 * even (round half to even). For j = 17, 16, ..: the multiples of 10^j on either side of V;
 * the first j where one lies in the interval gives the shortest digits, the nearer of the
 * two if both do (David Gay's mode 0, which repr uses). 0 (the printf search decides) for a
 * tie between the two, or outside the range. */
#ifdef __SIZEOF_INT128__
typedef unsigned __int128 u128;

static const uint64_t P10[19] = {1ull,
                                 10ull,
                                 100ull,
                                 1000ull,
                                 10000ull,
                                 100000ull,
                                 1000000ull,
                                 10000000ull,
                                 100000000ull,
                                 1000000000ull,
                                 10000000000ull,
                                 100000000000ull,
                                 1000000000000ull,
                                 10000000000000ull,
                                 100000000000000ull,
                                 1000000000000000ull,
                                 10000000000000000ull,
                                 100000000000000000ull,
                                 1000000000000000000ull};

static u128 pow10_128(int k) { /* k <= 22 */
    u128 p = 1;
    for (int i = 0; i < k; i++) p *= 10u;
    return p;
}

static int shortest_exact(double x, char *digits, int *decpt) {
    if (!(x >= 1e-6 && x < 4503599627370496.0)) return 0; /* [1e-6, 2^52) */
    int e2;
    double f = frexp(x, &e2);
    uint64_t m = (uint64_t)ldexp(f, 53);
    int s = 53 - e2; /* x = m / 2^s, s >= 1 */
    if (m == (1ull << 52)) return 0;  /* a power of two: the interval is lopsided */
    int E = (int)floor(log10(x));
    for (int pass = 0; pass < 2; pass++) { /* log10 may be one off at a power of ten */
        int k = 16 - E;
        if (k < 0 || k > 22) return 0;
        u128 p = pow10_128(k);
        u128 N = (u128)m * p;
        uint64_t V = (uint64_t)(N >> s);
        if (V >= P10[17]) {
            E++;
            continue;
        }
        if (V < P10[16]) {
            E--;
            continue;
        }
        u128 mask = ((u128)1 << s) - 1, half = (u128)1 << (s - 1);
        u128 Vf = N & mask;
        u128 Nl = (u128)(2 * m - 1) * p, Nh = (u128)(2 * m + 1) * p;
        uint64_t Il = (uint64_t)(Nl >> (s + 1)), Ih = (uint64_t)(Nh >> (s + 1));
        u128 bmask = ((u128)1 << (s + 1)) - 1;
        int Rl = (Nl & bmask) != 0, Rh = (Nh & bmask) != 0;
        int incl = (m & 1) == 0;
        for (int j = 17; j >= 0; j--) {
            uint64_t q = V / P10[j];
            uint64_t c1 = q * P10[j], c2 = c1 + P10[j];
            /* c1 <= V < hi, c2 > V > lo: each needs only its other end checked */
            int in1 = incl ? (c1 > Il || (c1 == Il && !Rl)) : (c1 > Il);
            int in2 = incl ? (c2 <= Ih) : (c2 < Ih || (c2 == Ih && Rh));
            if (!in1 && !in2) continue;
            uint64_t c = in1 ? c1 : c2;
            if (in1 && in2) { /* the nearer to V = V + Vf / 2^s */
                uint64_t d1 = V - c1, d2 = c2 - V;
                if (d2 >= d1 + 2)
                    c = c1;
                else if (d1 >= d2)
                    c = (d1 == d2 && Vf == 0) ? 0 : c2;
                else /* d2 == d1 + 1: c1 iff Vf < 1/2 */
                    c = Vf < half ? c1 : (Vf > half ? c2 : 0);
                if (c == 0) return 0; /* a tie: leave it to the printf search */
            }
            char buf[24];
            int n = sprintf(buf, "%llu", (unsigned long long)c);
            *decpt = E + 1 + (n - 17);
            while (n > 1 && buf[n - 1] == '0') n--;
            memcpy(digits, buf, (size_t)n);
            digits[n] = 0;
            return n;
        }
        return 0; /* not reached: 17 digits always lie in the interval */
    }
    return 0;
}
#else /* no 128-bit integers: the printf search alone */
static int shortest_exact(double x, char *digits, int *decpt) {
    (void)x, (void)digits, (void)decpt;
    return 0;
}
#endif

static int shortest(double x, char *digits, int *decpt) {
    int n = shortest_exact(x, digits, decpt);
    if (n) return n;
    if (x < DBL_MIN) {
        for (int p = 1; p <= 17 && !n; p++) n = try_digits(x, p, 1, digits, decpt);
    } else {
        n = try_digits(x, 15, 0, digits, decpt);
        if (!n) n = try_digits(x, 16, 1, digits, decpt);
        if (!n) n = try_digits(x, 17, 0, digits, decpt);
    }
    while (n > 1 && digits[n - 1] == '0') n--;
    digits[n] = 0;
    return n;
}

/* repr(x) into out; its length */
int traction_repr(double x, char *out) {
    if (isnan(x)) return sprintf(out, "nan");
    if (isinf(x)) return sprintf(out, x < 0 ? "-inf" : "inf");
    int k = 0;
    if (signbit(x)) {
        out[k++] = '-';
        x = -x;
    }
    if (x == 0.0) return k + sprintf(out + k, "0.0");
    char d[24];
    int decpt, n = shortest(x, d, &decpt);
    if (decpt <= -4 || decpt > 16) { /* repr's exponent form: 1e-05, 1.5e+16 */
        out[k++] = d[0];
        if (n > 1) {
            out[k++] = '.';
            memcpy(out + k, d + 1, (size_t)(n - 1));
            k += n - 1;
        }
        int e = decpt - 1;
        return k + sprintf(out + k, "e%c%02d", e < 0 ? '-' : '+', e < 0 ? -e : e);
    }
    if (decpt <= 0) {
        out[k++] = '0';
        out[k++] = '.';
        for (int j = 0; j < -decpt; j++) out[k++] = '0';
        memcpy(out + k, d, (size_t)n);
        return k + n;
    }
    if (decpt >= n) {
        memcpy(out + k, d, (size_t)n);
        k += n;
        for (int j = n; j < decpt; j++) out[k++] = '0';
        out[k++] = '.';
        out[k++] = '0';
        return k;
    }
    memcpy(out + k, d, (size_t)decpt);
    k += decpt;
    out[k++] = '.';
    memcpy(out + k, d + decpt, (size_t)(n - decpt));
    return k + n - decpt;
}

/* the longest a row's field can be ("-2.2250738585072014e-308", "-9223372036854775808") */
int traction_rowfmt_field_max(void) { return 24; }

/* n_rows rows of n_cols cells (8 bytes each, native order) into out (cap bytes): a cell is
 * an int64 where its row's pattern marks it (masks[pat[r]*n_cols + c] != 0), else a double.
 * Returns the bytes written, or -1 if out is too small. */
long traction_rowfmt(const unsigned char *cells, const unsigned short *pat, long n_rows,
                     int n_cols, const unsigned char *masks, char *out, long cap) {
    long k = 0;
    char f[40];
    for (long r = 0; r < n_rows; r++) {
        const unsigned char *m = masks + (size_t)pat[r] * (size_t)n_cols;
        const unsigned char *row = cells + (size_t)r * (size_t)n_cols * 8;
        uint32_t c = 0xffffffffu;
        if (k + (long)n_cols * 25 + 16 > cap) return -1;
        for (int j = 0; j < n_cols; j++) {
            int len;
            if (m[j]) {
                long long v;
                memcpy(&v, row + 8 * j, 8);
                len = sprintf(f, "%lld", v);
            } else {
                double v;
                memcpy(&v, row + 8 * j, 8);
                len = traction_repr(v, f);
            }
            if (j) {
                out[k++] = ',';
                c = crc_update(c, "\x1f", 1);
            }
            memcpy(out + k, f, (size_t)len);
            k += len;
            c = crc_update(c, f, (size_t)len);
        }
        k += sprintf(out + k, ",%08x\r\n", (unsigned)(c ^ 0xffffffffu));
    }
    return k;
}
