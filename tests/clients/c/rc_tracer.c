/* rc_tracer: the tracer contract's executable example, in C99 with libm only.
 *
 * Reads raycheck's canonical JSON scene (`raycheck export --to json`, the
 * harness's {scene_json}) and writes the library-free image format (a .npyd
 * folder of .npy files), exactly as docs/tracer-contract.md specifies. It
 * implements a declared subset: spheres, cubes and planes with any affine
 * transform, POV-Ray's classic Phong + ambient, point lights with optional
 * inverse-square falloff, hard shadows and mirror reflection. Anything else
 * (other shapes, CSG, refraction, filtered shadows) it leaves to the
 * capabilities, so raycheck reports those scenes as NOT SUPPORTED.
 *
 *   rc_tracer --capabilities
 *   rc_tracer SCENE.json -o OUT.npyd
 *
 * Build: cc -std=c99 -O2 -o rc_tracer rc_tracer.c -lm
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- a minimal JSON reader (objects, arrays, numbers, strings, true/false/null) ---- */

enum { J_NULL, J_BOOL, J_NUM, J_STR, J_ARR, J_OBJ };
typedef struct J {
    int type;
    double num;
    char *str;        /* J_STR value, or the key of an object member */
    struct J *kids;   /* array items / object members */
    int n, cap;
    char *key;
} J;

static const char *src;
static void die(const char *what) { fprintf(stderr, "rc_tracer: %s\n", what); exit(2); }
static void ws(void) { while (*src == ' ' || *src == '\n' || *src == '\r' || *src == '\t') src++; }

static void push(J *p, J *k) {
    if (p->n == p->cap) {
        p->cap = p->cap ? 2 * p->cap : 4;
        p->kids = realloc(p->kids, (size_t)p->cap * sizeof(J));
        if (!p->kids) die("out of memory");
    }
    p->kids[p->n++] = *k;
}

static char *parse_string(void) {
    size_t cap = 16, n = 0;
    char *s = malloc(cap);
    if (*src != '"') die("JSON: expected a string");
    src++;
    while (*src && *src != '"') {
        char c = *src++;
        if (c == '\\') {
            c = *src++;
            if (c == 'n') c = '\n'; else if (c == 't') c = '\t'; else if (c == 'u') { src += 4; c = '?'; }
            else if (c == 'b' || c == 'f' || c == 'r') c = ' ';
        }
        if (n + 1 >= cap) s = realloc(s, cap *= 2);
        s[n++] = c;
    }
    if (*src != '"') die("JSON: unterminated string");
    src++;
    s[n] = 0;
    return s;
}

static J parse_value(void) {
    J v;
    memset(&v, 0, sizeof v);
    ws();
    if (*src == '{') {
        v.type = J_OBJ;
        src++; ws();
        if (*src == '}') { src++; return v; }
        for (;;) {
            ws();
            char *key = parse_string();
            ws();
            if (*src++ != ':') die("JSON: expected ':'");
            J k = parse_value();
            k.key = key;
            push(&v, &k);
            ws();
            if (*src == ',') { src++; continue; }
            if (*src == '}') { src++; return v; }
            die("JSON: expected ',' or '}'");
        }
    }
    if (*src == '[') {
        v.type = J_ARR;
        src++; ws();
        if (*src == ']') { src++; return v; }
        for (;;) {
            J k = parse_value();
            push(&v, &k);
            ws();
            if (*src == ',') { src++; continue; }
            if (*src == ']') { src++; return v; }
            die("JSON: expected ',' or ']'");
        }
    }
    if (*src == '"') { v.type = J_STR; v.str = parse_string(); return v; }
    if (!strncmp(src, "true", 4)) { v.type = J_BOOL; v.num = 1; src += 4; return v; }
    if (!strncmp(src, "false", 5)) { v.type = J_BOOL; src += 5; return v; }
    if (!strncmp(src, "null", 4)) { v.type = J_NULL; src += 4; return v; }
    char *end;
    v.type = J_NUM;
    v.num = strtod(src, &end);
    if (end == src) die("JSON: unexpected character");
    src = end;
    return v;
}

static J *get(J *o, const char *key) {
    for (int i = 0; o && o->type == J_OBJ && i < o->n; i++)
        if (!strcmp(o->kids[i].key, key)) return &o->kids[i];
    return NULL;
}
static J *need(J *o, const char *key) {
    J *v = get(o, key);
    if (!v) { fprintf(stderr, "rc_tracer: scene: missing field %s\n", key); exit(2); }
    return v;
}
static double num(J *o, const char *key) { return need(o, key)->num; }

/* ---- vectors ---- */

typedef struct { double x, y, z; } V;
static V v3(double x, double y, double z) { V r = {x, y, z}; return r; }
static V add(V a, V b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
static V sub(V a, V b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
static V mul(V a, double s) { return v3(a.x * s, a.y * s, a.z * s); }
static V hadamard(V a, V b) { return v3(a.x * b.x, a.y * b.y, a.z * b.z); }
static double dot(V a, V b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
static double len(V a) { return sqrt(dot(a, a)); }
static V unit(V a) { return mul(a, 1.0 / len(a)); }
static double maxabs(V a) { return fmax(fabs(a.x), fmax(fabs(a.y), fabs(a.z))); }
static V vec(J *a) { return v3(a->kids[0].num, a->kids[1].num, a->kids[2].num); }

/* ---- the scene ---- */

enum { SPHERE, CUBE, PLANE };
typedef struct {
    double color[3], ambient, diffuse, specular, shininess, reflect;
} Material;
typedef struct {
    int shape;
    double m[3][4], inv[3][4]; /* world_from_object, object_from_world (rows 0..2) */
    Material mat;
} Object;
typedef struct { V pos, color; int inverse_square; } Light;

static Object *objs; static int n_objs;
static Light *lights; static int n_lights;
static V bg, ambient_light;
static int max_depth;
static double adc_bailout; /* POV-Ray's adaptive depth control */

static void mat34(J *a, double m[3][4]) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 4; j++) m[i][j] = a->kids[i].kids[j].num;
}
static V xform_point(double m[3][4], V p) {
    return v3(m[0][0] * p.x + m[0][1] * p.y + m[0][2] * p.z + m[0][3],
              m[1][0] * p.x + m[1][1] * p.y + m[1][2] * p.z + m[1][3],
              m[2][0] * p.x + m[2][1] * p.y + m[2][2] * p.z + m[2][3]);
}
static V xform_vec(double m[3][4], V d) {
    return v3(m[0][0] * d.x + m[0][1] * d.y + m[0][2] * d.z,
              m[1][0] * d.x + m[1][1] * d.y + m[1][2] * d.z,
              m[2][0] * d.x + m[2][1] * d.y + m[2][2] * d.z);
}
static V xform_normal(double inv[3][4], V n) { /* by the transpose of M^-1 */
    return v3(inv[0][0] * n.x + inv[1][0] * n.y + inv[2][0] * n.z,
              inv[0][1] * n.x + inv[1][1] * n.y + inv[2][1] * n.z,
              inv[0][2] * n.x + inv[1][2] * n.y + inv[2][2] * n.z);
}

/* ---- intersection in object space: nearest t > tmin, with the object-space normal ---- */

static int hit_object(const Object *ob, V o, V d, double tmin, double *t_out, V *n_obj) {
    double best = INFINITY;
    V nb = v3(0, 0, 0);
    if (ob->shape == SPHERE) {
        /* Cancellation-free roots of |o + t d|^2 = 1. */
        double a = dot(d, d), b = dot(o, d), c = dot(o, o) - 1.0;
        V closest = sub(o, mul(d, b / a));
        double disc = a * (1.0 - dot(closest, closest)); /* b^2 - ac, without cancellation */
        if (disc >= 0) {
            double q = -(b + copysign(sqrt(disc), b));
            double r[2] = {q / a, q != 0 ? c / q : q / a};
            for (int i = 0; i < 2; i++)
                if (r[i] > tmin && r[i] < best) best = r[i];
            if (best < INFINITY) nb = add(o, mul(d, best));
        }
    } else if (ob->shape == CUBE) {
        /* Slab test; the normal is the face whose slab bounds the entry (or exit). */
        double t0 = -INFINITY, t1 = INFINITY;
        int f0 = -1, f1 = -1;
        double oo[3] = {o.x, o.y, o.z}, dd[3] = {d.x, d.y, d.z};
        for (int i = 0; i < 3; i++) {
            if (dd[i] == 0) {
                if (oo[i] < -1 || oo[i] > 1) return 0;
                continue;
            }
            double a = (-1 - oo[i]) / dd[i], b = (1 - oo[i]) / dd[i];
            if (a > b) { double s = a; a = b; b = s; }
            if (a > t0) { t0 = a; f0 = i; }
            if (b < t1) { t1 = b; f1 = i; }
        }
        if (t0 > t1) return 0;
        int f = -1;
        if (t0 > tmin) { best = t0; f = f0; } else if (t1 > tmin) { best = t1; f = f1; }
        if (f < 0) return 0;
        V p = add(o, mul(d, best));
        double pp[3] = {p.x, p.y, p.z}, nn[3] = {0, 0, 0};
        nn[f] = pp[f] > 0 ? 1 : -1;
        nb = v3(nn[0], nn[1], nn[2]);
    } else { /* PLANE y = 0, normal +y */
        if (d.y != 0) {
            double t = -o.y / d.y;
            if (t > tmin) { best = t; nb = v3(0, 1, 0); }
        }
    }
    if (best == INFINITY) return 0;
    *t_out = best;
    *n_obj = nb;
    return 1;
}

typedef struct { double t; int obj; V p, n; } Hit; /* n: outward world unit normal */

/* World rays o + t d, t in (tmin, tmax); the same t in object space (d' = M^-1 d). */
static int intersect(V o, V d, double tmin, double tmax, Hit *h) {
    h->t = INFINITY;
    h->obj = -1;
    for (int i = 0; i < n_objs; i++) {
        double t;
        V no;
        V oo = xform_point(objs[i].inv, o), dd = xform_vec(objs[i].inv, d);
        if (hit_object(&objs[i], oo, dd, tmin, &t, &no) && t < tmax && t < h->t) {
            h->t = t;
            h->obj = i;
            h->n = unit(xform_normal(objs[i].inv, no));
        }
    }
    if (h->obj < 0) return 0;
    h->p = add(o, mul(d, h->t));
    return 1;
}

/* Secondary rays start off the surface by a relative error bound (the contract allows
 * up to 1e-6 of the scene's scale; this is far below). */
static V offset(V p, V n_geo, V dir) {
    double delta = 1e-10 * (1.0 + maxabs(p));
    return add(p, mul(n_geo, dot(n_geo, dir) >= 0 ? delta : -delta));
}

/* ---- shading: POV-Ray 3.7's classic model, docs/shading.md ---- */

static V radiance(V o, V d, int depth, double weight, Hit *first, double *lit) {
    if (depth > max_depth) return v3(0, 0, 0);
    Hit h;
    if (!intersect(o, d, 0.0, INFINITY, &h)) {
        if (first) first->obj = -1;
        return bg;
    }
    if (first) *first = h;
    const Material *m = &objs[h.obj].mat;
    V C = v3(m->color[0], m->color[1], m->color[2]);
    V D = unit(d);
    V N = dot(h.n, D) > 0 ? mul(h.n, -1) : h.n; /* facing the ray */
    V R = sub(D, mul(N, 2 * dot(D, N)));
    V I = mul(hadamard(C, ambient_light), m->ambient); /* alpha = 1: no transmission here */
    for (int k = 0; k < n_lights; k++) {
        V L = sub(lights[k].pos, h.p);
        double dist = len(L);
        V Lh = mul(L, 1.0 / dist);
        double nl = dot(N, Lh);
        if (first) lit[k] = 0;
        if (nl < 1e-10) continue;
        V org = offset(h.p, h.n, Lh);
        Hit s;
        /* Feelers end at the light: t in (0, 1) along org + (light - org) t. */
        double vis = intersect(org, sub(lights[k].pos, org), 0.0, 1.0 - 1e-12, &s) ? 0.0 : 1.0;
        if (first) lit[k] = vis;
        if (vis == 0) continue;
        V Lc = lights[k].color;
        if (lights[k].inverse_square) Lc = mul(Lc, 1.0 / (dist * dist));
        I = add(I, mul(hadamard(C, Lc), m->diffuse * nl));
        double c = dot(R, Lh);
        if (m->specular > 0 && c > 0) I = add(I, mul(Lc, m->specular * pow(c, m->shininess)));
    }
    /* A reflected ray whose weight (the product of reflect factors) falls below the bailout is black. */
    if (m->reflect > 0 && weight * m->reflect >= adc_bailout) {
        V org = offset(h.p, h.n, R);
        I = add(I, mul(radiance(org, R, depth + 1, weight * m->reflect, NULL, NULL), m->reflect));
    }
    return I;
}

/* ---- the .npyd image: one NPY 1.0 file per channel group ---- */

static void write_npy(const char *dir, const char *name, const char *descr, int rows, int cols, int k,
                      const void *data, size_t item) {
    char path[4096], header[256];
    snprintf(path, sizeof path, "%s/%s.npy", dir, name);
    FILE *f = fopen(path, "wb");
    if (!f) { fprintf(stderr, "rc_tracer: cannot write %s (does the folder exist?)\n", path); exit(1); }
    int n = k ? snprintf(header, sizeof header, "{'descr': '%s', 'fortran_order': False, 'shape': (%d, %d, %d), }",
                         descr, rows, cols, k)
              : snprintf(header, sizeof header, "{'descr': '%s', 'fortran_order': False, 'shape': (%d, %d), }",
                         descr, rows, cols);
    int total = 10 + n + 1, pad = (64 - total % 64) % 64;
    unsigned short hl = (unsigned short)(n + pad + 1);
    fwrite("\x93NUMPY\x01\x00", 1, 8, f);
    unsigned char le[2] = {(unsigned char)(hl & 0xff), (unsigned char)(hl >> 8)};
    fwrite(le, 1, 2, f);
    fwrite(header, 1, (size_t)n, f);
    for (int i = 0; i < pad; i++) fputc(' ', f);
    fputc('\n', f);
    fwrite(data, item, (size_t)rows * cols * (k ? k : 1), f); /* little-endian hosts (x86, ARM) */
    if (fclose(f) != 0) { fprintf(stderr, "rc_tracer: write failed: %s\n", path); exit(1); }
}

static const char *CAPS =
    "{\"contract\": 1, \"name\": \"rc_tracer 0.1 (raycheck's C99 reference client)\", \"precision\": \"float64\",\n"
    " \"shapes\": [\"sphere\", \"cube\", \"plane\"], \"features\": [\"shadows\", \"reflection\", \"falloff\"],\n"
    " \"aovs\": [\"R\", \"G\", \"B\", \"Z\", \"P\", \"N\", \"id\", \"lit\"],\n"
    " \"image_output\": \"npy\", \"scene_input\": \"json\"}\n";

int main(int argc, char **argv) {
    if (argc == 2 && !strcmp(argv[1], "--capabilities")) { fputs(CAPS, stdout); return 0; }
    if (argc != 4 || strcmp(argv[2], "-o")) die("usage: rc_tracer SCENE.json -o OUT.npyd | rc_tracer --capabilities");
    FILE *f = fopen(argv[1], "rb");
    if (!f) die("cannot open the scene file");
    fseek(f, 0, SEEK_END);
    long size = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *text = malloc((size_t)size + 1);
    if (fread(text, 1, (size_t)size, f) != (size_t)size) die("cannot read the scene file");
    text[size] = 0;
    fclose(f);
    src = text;
    J doc = parse_value();

    J *cam = need(&doc, "camera"), *rs = need(&doc, "render");
    V eye = vec(need(cam, "eye")), u = vec(need(cam, "u")), v = vec(need(cam, "v")), n = vec(need(cam, "n"));
    double N = num(cam, "distance"), W = num(cam, "half_width"), H = num(cam, "half_height");
    int nc = (int)need(cam, "resolution")->kids[0].num, nr = (int)need(cam, "resolution")->kids[1].num;
    int k_samples = (int)num(rs, "samples");
    max_depth = (int)num(rs, "max_depth");
    adc_bailout = get(rs, "adc_bailout") ? num(rs, "adc_bailout") : 0.0;
    bg = vec(need(rs, "background"));
    ambient_light = vec(need(rs, "ambient_light"));
    J *jl = need(&doc, "lights");
    n_lights = jl->n;
    lights = calloc((size_t)(n_lights + 1), sizeof(Light));
    for (int i = 0; i < n_lights; i++) {
        lights[i].pos = vec(need(&jl->kids[i], "position"));
        lights[i].color = vec(need(&jl->kids[i], "color"));
        lights[i].inverse_square = !strcmp(need(&jl->kids[i], "falloff")->str, "inverse_square");
    }
    J *jo = need(&doc, "objects");
    n_objs = jo->n;
    objs = calloc((size_t)(n_objs + 1), sizeof(Object));
    for (int i = 0; i < n_objs; i++) {
        J *o = &jo->kids[i];
        const char *shape = need(o, "shape")->str;
        if (!strcmp(shape, "sphere")) objs[i].shape = SPHERE;
        else if (!strcmp(shape, "cube")) objs[i].shape = CUBE;
        else if (!strcmp(shape, "plane")) objs[i].shape = PLANE;
        else { fprintf(stderr, "rc_tracer: shape %s is not supported (see --capabilities)\n", shape); return 3; }
        mat34(need(o, "world_from_object"), objs[i].m);
        mat34(need(o, "object_from_world"), objs[i].inv);
        J *m = need(o, "material");
        for (int c = 0; c < 3; c++) objs[i].mat.color[c] = need(m, "color")->kids[c].num;
        objs[i].mat.ambient = num(m, "ambient");
        objs[i].mat.diffuse = num(m, "diffuse");
        objs[i].mat.specular = num(m, "specular");
        objs[i].mat.shininess = num(m, "shininess");
        objs[i].mat.reflect = num(m, "reflect");
        if (num(m, "transmit") > 0) { fputs("rc_tracer: transmit is not supported (see --capabilities)\n", stderr); return 3; }
    }

    size_t px = (size_t)nc * nr;
    double *rgb = calloc(px * 3, sizeof(double)), *Z = calloc(px, sizeof(double));
    double *P = calloc(px * 3, sizeof(double)), *Nn = calloc(px * 3, sizeof(double));
    double *lit = calloc(px * (size_t)(n_lights ? n_lights : 1), sizeof(double));
    int *id = calloc(px, sizeof(int));
    double *lit_px = calloc((size_t)(n_lights + 1), sizeof(double));
    for (int i = 0; i < nr; i++) {
        for (int c = 0; c < nc; c++) {
            size_t q = (size_t)i * nc + c;
            /* The AOVs belong to the pixel-centre ray: dir = u_c u + v_r v - N n, row 0 at the top. */
            double uc = W * (2.0 * (c + 0.5) / nc - 1.0), vr = H * (1.0 - 2.0 * (i + 0.5) / nr);
            V dir = sub(add(mul(u, uc), mul(v, vr)), mul(n, N));
            Hit h;
            V col = radiance(eye, dir, 1, 1.0, &h, lit_px);
            if (k_samples > 1) { /* a k x k grid, box filter */
                col = v3(0, 0, 0);
                for (int a = 0; a < k_samples; a++)
                    for (int b = 0; b < k_samples; b++) {
                        double uu = W * (2.0 * (c + (b + 0.5) / k_samples) / nc - 1.0);
                        double vv = H * (1.0 - 2.0 * (i + (a + 0.5) / k_samples) / nr);
                        col = add(col, radiance(eye, sub(add(mul(u, uu), mul(v, vv)), mul(n, N)), 1, 1.0, NULL, NULL));
                    }
                col = mul(col, 1.0 / (k_samples * k_samples));
            }
            rgb[3 * q] = col.x; rgb[3 * q + 1] = col.y; rgb[3 * q + 2] = col.z;
            id[q] = h.obj;
            if (h.obj >= 0) {
                Z[q] = h.t * len(dir); /* distance, not t */
                P[3 * q] = h.p.x; P[3 * q + 1] = h.p.y; P[3 * q + 2] = h.p.z;
                Nn[3 * q] = h.n.x; Nn[3 * q + 1] = h.n.y; Nn[3 * q + 2] = h.n.z;
                for (int k = 0; k < n_lights; k++) lit[q * n_lights + k] = lit_px[k];
            } else {
                Z[q] = INFINITY;
            }
        }
    }
    const char *out = argv[3];
    write_npy(out, "rgb", "<f8", nr, nc, 3, rgb, sizeof(double));
    write_npy(out, "Z", "<f8", nr, nc, 0, Z, sizeof(double));
    write_npy(out, "P", "<f8", nr, nc, 3, P, sizeof(double));
    write_npy(out, "N", "<f8", nr, nc, 3, Nn, sizeof(double));
    write_npy(out, "id", "<i4", nr, nc, 0, id, sizeof(int));
    if (n_lights) write_npy(out, "lit", "<f8", nr, nc, n_lights, lit, sizeof(double));
    return 0;
}
